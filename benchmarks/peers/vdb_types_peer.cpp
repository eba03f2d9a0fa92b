// libopenvdb as an oracle for the value types pyopenvdb cannot handle
// (double, int32, int64, vec3d, vec3i, mask; also float, vec3s, bool).
// Used by tests/test_vdb_libopenvdb.py.
//
//   vdb_types_peer write OUT.vdb   writes one grid per type (leaves, 8/128-tiles,
//                                  inactive values, half floats for "double_half")
//   vdb_types_peer dump IN.vdb     prints every grid: "grid NAME TYPE HALF COUNT",
//                                  then "v x y z value..." per active voxel and
//                                  "t x0 y0 z0 x1 y1 z1 value..." per active tile
#include <openvdb/openvdb.h>
#include <openvdb/io/File.h>

#include <cinttypes>
#include <cstdio>
#include <string>

using namespace openvdb;

static void put(double v) { std::printf(" %.17g", v); }
static void put(float v) { std::printf(" %.9g", double(v)); }
static void put(int32_t v) { std::printf(" %" PRId32, v); }
static void put(int64_t v) { std::printf(" %" PRId64, v); }
static void put(bool v) { std::printf(" %d", int(v)); }
template <typename T> static void put(const math::Vec3<T>& v) { put(v.x()); put(v.y()); put(v.z()); }

template <typename GridT>
static bool dumpAs(const GridBase::Ptr& base)
{
    auto grid = gridPtrCast<GridT>(base);
    if (!grid) return false;
    std::printf("grid %s %s %d %" PRIu64 "\n", grid->getName().c_str(), grid->valueType().c_str(),
                int(grid->saveFloatAsHalf()), uint64_t(grid->activeVoxelCount()));
    for (auto it = grid->cbeginValueOn(); it; ++it) {
        if (it.isVoxelValue()) {
            const Coord c = it.getCoord();
            std::printf("v %d %d %d", c.x(), c.y(), c.z());
        } else {
            const CoordBBox b = it.getBoundingBox();
            std::printf("t %d %d %d %d %d %d", b.min().x(), b.min().y(), b.min().z(), b.max().x(), b.max().y(),
                        b.max().z());
        }
        put(*it);
        std::printf("\n");
    }
    return true;
}

template <typename GridT, typename F>
static typename GridT::Ptr make(const std::string& name, F value)
{
    auto grid = GridT::create();
    grid->setName(name);
    auto acc = grid->getAccessor();
    for (int n = 0; n < 300; ++n) {
        const Coord c((n * 37) % 191 - 95, (n * 53) % 173 - 86, (n * 71) % 157 - 78);
        acc.setValueOn(c, value(n));
        if (n % 3 == 0) acc.setValueOff(c.offsetBy(1, 0, 0), value(n + 1000));  // inactive, not background
    }
    grid->fill(CoordBBox(Coord(1024, 0, 0), Coord(1024 + 127, 127, 127)), value(7), true);  // a 128-tile
    grid->fill(CoordBBox(Coord(2048, 8, 16), Coord(2048 + 7, 15, 23)), value(8), true);  // an 8-tile
    grid->setTransform(math::Transform::createLinearTransform(0.25));
    return grid;
}

int main(int argc, char** argv)
{
    if (argc != 3) {
        std::fprintf(stderr, "usage: %s write OUT.vdb | dump IN.vdb\n", argv[0]);
        return 2;
    }
    initialize();
    const std::string mode = argv[1];
    if (mode == "write") {
        GridPtrVec grids;
        grids.push_back(make<FloatGrid>("float", [](int n) { return 0.5f * float(n) - 3.25f; }));
        grids.push_back(make<DoubleGrid>("double", [](int n) { return 1.0 / (n + 3.0); }));
        auto half = make<DoubleGrid>("double_half", [](int n) { return 1.0 / (n + 3.0); });
        half->setSaveFloatAsHalf(true);
        grids.push_back(half);
        grids.push_back(make<Int32Grid>("int32", [](int n) { return int32_t(n * 7919 - 100000); }));
        grids.push_back(make<Int64Grid>("int64", [](int n) { return int64_t(n) * 4000000000LL - 7; }));
        grids.push_back(make<Vec3SGrid>("vec3s", [](int n) { return Vec3s(float(n), -0.5f * float(n), 0.125f); }));
        grids.push_back(make<Vec3DGrid>("vec3d", [](int n) { return Vec3d(1.0 / (n + 1.0), -double(n), 1e-9); }));
        grids.push_back(make<Vec3IGrid>("vec3i", [](int n) { return Vec3i(n, -n, n * n); }));
        grids.push_back(make<BoolGrid>("bool", [](int n) { return (n % 2) == 0; }));
        grids.push_back(make<MaskGrid>("mask", [](int) { return true; }));
        io::File file(argv[2]);
        file.write(grids);
        file.close();
        return 0;
    }
    if (mode == "dump") {
        io::File file(argv[2]);
        file.open(false);
        GridPtrVecPtr grids = file.getGrids();
        file.close();
        for (auto& g : *grids) {
            if (!(dumpAs<FloatGrid>(g) || dumpAs<DoubleGrid>(g) || dumpAs<Int32Grid>(g) || dumpAs<Int64Grid>(g)
                  || dumpAs<Vec3SGrid>(g) || dumpAs<Vec3DGrid>(g) || dumpAs<Vec3IGrid>(g) || dumpAs<BoolGrid>(g)
                  || dumpAs<MaskGrid>(g))) {
                std::printf("grid %s unsupported 0 0\n", g->getName().c_str());
            }
        }
        return 0;
    }
    return 2;
}
