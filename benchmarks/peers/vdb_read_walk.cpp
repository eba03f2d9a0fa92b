// Peer for benchmarks/bench_vdb_io.py: OpenVDB's own reading of one Vec3f grid
// (io::File::readGrid) followed by a walk that copies every active voxel (tiles
// expanded) into flat arrays -- the C++ equivalent of vdbflow.read_grid +
// SparseGrid.coords()/values() -- and OpenVDB's own writing of that grid.
//
//   vdb_read_walk read  FILE.vdb GRID REPEATS  -> JSON {"best_s":..,"voxels":..,"checksum":..}
//   vdb_read_walk write FILE.vdb GRID OUT.vdb REPEATS -> JSON {"best_s":..}
#include <openvdb/openvdb.h>
#include <openvdb/io/File.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

using Clock = std::chrono::steady_clock;

static double seconds(Clock::time_point a, Clock::time_point b)
{
    return std::chrono::duration<double>(b - a).count();
}

int main(int argc, char** argv)
{
    if (argc < 5) {
        std::fprintf(stderr, "usage: %s read FILE GRID REPEATS | write FILE GRID OUT REPEATS\n", argv[0]);
        return 2;
    }
    openvdb::initialize();
    const std::string mode = argv[1], path = argv[2], name = argv[3];
    if (mode == "read") {
        const int repeats = std::atoi(argv[4]);
        double best = 1e30;
        size_t count = 0;
        double checksum = 0.0;
        for (int r = 0; r < repeats; ++r) {
            auto t0 = Clock::now();
            openvdb::io::File file(path);
            file.open(/*delayLoad=*/false);
            auto grid = openvdb::gridPtrCast<openvdb::Vec3SGrid>(file.readGrid(name));
            file.close();
            const size_t n = grid->activeVoxelCount();
            std::vector<int32_t> ijk;
            std::vector<float> vel;
            ijk.reserve(3 * n);
            vel.reserve(3 * n);
            for (auto it = grid->cbeginValueOn(); it; ++it) {
                const openvdb::Vec3f v = *it;
                if (it.isVoxelValue()) {
                    const openvdb::Coord c = it.getCoord();
                    ijk.insert(ijk.end(), {c.x(), c.y(), c.z()});
                    vel.insert(vel.end(), {v.x(), v.y(), v.z()});
                } else {
                    const openvdb::CoordBBox box = it.getBoundingBox();
                    for (auto c = box.begin(); c; ++c) {
                        ijk.insert(ijk.end(), {(*c).x(), (*c).y(), (*c).z()});
                        vel.insert(vel.end(), {v.x(), v.y(), v.z()});
                    }
                }
            }
            auto t1 = Clock::now();
            best = std::min(best, seconds(t0, t1));
            count = ijk.size() / 3;
            checksum = 0.0;
            for (size_t k = 0; k < vel.size(); k += 997) checksum += vel[k];
        }
        std::printf("{\"best_s\": %.6f, \"voxels\": %zu, \"checksum\": %.9g}\n", best, count, checksum);
        return 0;
    }
    if (mode == "write" && argc >= 6) {
        const std::string out = argv[4];
        const int repeats = std::atoi(argv[5]);
        openvdb::io::File file(path);
        file.open(false);
        auto grid = file.readGrid(name);
        file.close();
        double best = 1e30;
        for (int r = 0; r < repeats; ++r) {
            auto t0 = Clock::now();
            openvdb::io::File o(out);
            o.write({grid});
            o.close();
            best = std::min(best, seconds(t0, Clock::now()));
        }
        std::printf("{\"best_s\": %.6f}\n", best);
        return 0;
    }
    std::fprintf(stderr, "unknown mode %s\n", mode.c_str());
    return 2;
}
