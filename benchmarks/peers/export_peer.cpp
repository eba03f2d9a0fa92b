// C++ peer for benchmarks/bench_dilate.py and benchmarks/bench_export.py.
//
//   export_peer dilate IN   -- IN: int32 n, int32 iterations, int32 repeats, int32 ijk[n*3]
//       Builds a Vec3fGrid with those active voxels and times
//       openvdb::tools::dilateActiveValues(tree, iterations, NN_FACE) (topology
//       only), single-threaded and threaded, best of `repeats` (each on a fresh copy).
//   export_peer mesh IN     -- IN: int32 npts, int32 ntris, int32 repeats, float band,
//                              float pts[npts*3] (index space), int32 tris[ntris*3]
//       Times openvdb::tools::meshToUnsignedDistanceField<FloatGrid> with an
//       identity transform and the given band (voxels), single-threaded and threaded.
//
// Prints one line of JSON: {"serial_s":..., "threaded_s":..., "active":...}.
#include <openvdb/openvdb.h>
#include <openvdb/tools/MeshToVolume.h>
#include <openvdb/tools/Morphology.h>
#include <tbb/global_control.h>

#include <chrono>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <memory>
#include <string>
#include <vector>

template <typename T>
static void readv(std::ifstream& in, T* p, size_t n) {
    in.read(reinterpret_cast<char*>(p), sizeof(T) * n);
    if (!in) { std::cerr << "peer: short input\n"; std::exit(2); }
}

static double now() {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

static int dilate(std::ifstream& in) {
    int32_t n, iters, reps;
    readv(in, &n, 1); readv(in, &iters, 1); readv(in, &reps, 1);
    std::vector<int32_t> ijk(size_t(n) * 3);
    readv(in, ijk.data(), ijk.size());
    openvdb::Vec3fGrid::Ptr base = openvdb::Vec3fGrid::create(openvdb::Vec3f(0.0f));
    auto acc = base->getAccessor();
    for (int32_t i = 0; i < n; ++i)
        acc.setValueOn(openvdb::Coord(ijk[3 * i], ijk[3 * i + 1], ijk[3 * i + 2]), openvdb::Vec3f(1.0f));
    double best[2] = {std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity()};
    openvdb::Index64 active = 0;
    for (int threaded = 0; threaded < 2; ++threaded) {
        for (int r = 0; r < reps; ++r) {
            openvdb::Vec3fGrid::Ptr g = base->deepCopy();
            double t0 = now();
            openvdb::tools::dilateActiveValues(g->tree(), iters, openvdb::tools::NN_FACE,
                                               openvdb::tools::PRESERVE_TILES, threaded != 0);
            double t = now() - t0;
            if (t < best[threaded]) best[threaded] = t;
            active = g->activeVoxelCount();
        }
    }
    std::printf("{\"serial_s\": %.9f, \"threaded_s\": %.9f, \"active\": %llu}\n", best[0], best[1],
                static_cast<unsigned long long>(active));
    return 0;
}

static int mesh(std::ifstream& in) {
    int32_t npts, ntris, reps;
    float band;
    readv(in, &npts, 1); readv(in, &ntris, 1); readv(in, &reps, 1); readv(in, &band, 1);
    std::vector<float> p(size_t(npts) * 3);
    std::vector<int32_t> t(size_t(ntris) * 3);
    readv(in, p.data(), p.size());
    readv(in, t.data(), t.size());
    std::vector<openvdb::Vec3s> pts(npts);
    for (int32_t i = 0; i < npts; ++i) pts[i] = openvdb::Vec3s(p[3 * i], p[3 * i + 1], p[3 * i + 2]);
    std::vector<openvdb::Vec3I> tris(ntris);
    for (int32_t i = 0; i < ntris; ++i) tris[i] = openvdb::Vec3I(t[3 * i], t[3 * i + 1], t[3 * i + 2]);
    std::vector<openvdb::Vec4I> quads;
    auto xform = openvdb::math::Transform::createLinearTransform(1.0);
    double best[2] = {std::numeric_limits<double>::infinity(), std::numeric_limits<double>::infinity()};
    openvdb::Index64 active = 0;
    for (int threaded = 0; threaded < 2; ++threaded) {
        std::unique_ptr<tbb::global_control> limit;
        if (!threaded) limit.reset(new tbb::global_control(tbb::global_control::max_allowed_parallelism, 1));
        for (int r = 0; r < reps; ++r) {
            double t0 = now();
            auto g = openvdb::tools::meshToUnsignedDistanceField<openvdb::FloatGrid>(*xform, pts, tris, quads, band);
            double dt = now() - t0;
            if (dt < best[threaded]) best[threaded] = dt;
            active = g->activeVoxelCount();
        }
    }
    std::printf("{\"serial_s\": %.9f, \"threaded_s\": %.9f, \"active\": %llu}\n", best[0], best[1],
                static_cast<unsigned long long>(active));
    return 0;
}

int main(int argc, char** argv) {
    if (argc != 3) { std::cerr << "usage: export_peer dilate|mesh IN\n"; return 2; }
    openvdb::initialize();
    std::ifstream in(argv[2], std::ios::binary);
    if (!in) { std::cerr << "peer: cannot open " << argv[2] << "\n"; return 2; }
    std::string mode = argv[1];
    if (mode == "dilate") return dilate(in);
    if (mode == "mesh") return mesh(in);
    std::cerr << "peer: unknown mode " << mode << "\n";
    return 2;
}
