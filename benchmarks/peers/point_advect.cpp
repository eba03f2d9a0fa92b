// C++ peer for benchmarks/bench_advect.py: OpenVDB's tools::PointAdvect on a
// Vec3f velocity grid built from a raw voxel list, timed single-threaded and
// threaded.  Input (little endian):
//   int32 nvox, int32 npts, int32 order, int32 steps, float dt,
//   double matrix[16] (column-vector index-to-world, row-major),
//   int32 ijk[nvox*3], float vel[nvox*3], double xyz_ws[npts*3]
// Output: float32 xyz[npts*3] after the single-threaded run, to argv[2];
// one line of JSON timings on stdout.  An optional argv[3] "staggered" makes the
// grid class GRID_STAGGERED and advects with PointAdvect<..., true> (OpenVDB's
// StaggeredBoxSampler: component c sampled at the index position + 0.5 along c).
#include <openvdb/openvdb.h>
#include <openvdb/tools/PointAdvect.h>

#include <chrono>
#include <cstdio>
#include <cstdint>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

template <typename T>
static void readv(std::ifstream& in, T* p, size_t n) {
    in.read(reinterpret_cast<char*>(p), sizeof(T) * n);
    if (!in) { std::cerr << "peer: short input\n"; std::exit(2); }
}

int main(int argc, char** argv) {
    if (argc != 3 && argc != 4) { std::cerr << "usage: point_advect IN OUT [staggered]\n"; return 2; }
    const bool staggered = argc == 4 && std::string(argv[3]) == "staggered";
    openvdb::initialize();
    std::ifstream in(argv[1], std::ios::binary);
    int32_t nvox, npts, order, steps;
    float dt;
    double m[16];
    readv(in, &nvox, 1); readv(in, &npts, 1); readv(in, &order, 1); readv(in, &steps, 1);
    readv(in, &dt, 1); readv(in, m, 16);
    std::vector<int32_t> ijk(size_t(nvox) * 3);
    std::vector<float> vel(size_t(nvox) * 3);
    std::vector<double> xyz(size_t(npts) * 3);
    readv(in, ijk.data(), ijk.size()); readv(in, vel.data(), vel.size()); readv(in, xyz.data(), xyz.size());

    // OpenVDB matrices act on row vectors: transpose the column-vector matrix.
    openvdb::math::Mat4d mat;
    for (int r = 0; r < 4; ++r) for (int c = 0; c < 4; ++c) mat(r, c) = m[c * 4 + r];
    auto grid = openvdb::Vec3fGrid::create(openvdb::Vec3f(0.0f));
    grid->setTransform(openvdb::math::Transform::createLinearTransform(mat));
    auto acc = grid->getAccessor();
    for (int32_t n = 0; n < nvox; ++n) {
        acc.setValue(openvdb::Coord(ijk[3 * n], ijk[3 * n + 1], ijk[3 * n + 2]),
                     openvdb::Vec3f(vel[3 * n], vel[3 * n + 1], vel[3 * n + 2]));
    }
    using Points = std::vector<openvdb::Vec3f>;
    Points start(npts);
    for (int32_t n = 0; n < npts; ++n)
        start[n] = openvdb::Vec3f(float(xyz[3 * n]), float(xyz[3 * n + 1]), float(xyz[3 * n + 2]));

    if (staggered) grid->setGridClass(openvdb::GRID_STAGGERED);
    Points single = start, threaded = start;
    std::chrono::steady_clock::time_point t0, t1, t2, t3;
    auto run = [&](auto& advect) {
        advect.setIntegrationOrder(order);
        advect.setThreaded(false);
        t0 = std::chrono::steady_clock::now();
        advect.advect(single, dt, steps);
        t1 = std::chrono::steady_clock::now();
        advect.setThreaded(true);
        t2 = std::chrono::steady_clock::now();
        advect.advect(threaded, dt, steps);
        t3 = std::chrono::steady_clock::now();
    };
    if (staggered) {
        openvdb::tools::PointAdvect<openvdb::Vec3fGrid, Points, true> advect(*grid);
        run(advect);
    } else {
        openvdb::tools::PointAdvect<openvdb::Vec3fGrid, Points, false> advect(*grid);
        run(advect);
    }

    std::ofstream out(argv[2], std::ios::binary);
    for (const auto& p : single) out.write(reinterpret_cast<const char*>(p.asPointer()), sizeof(float) * 3);
    std::printf("{\"single_s\": %.6f, \"threaded_s\": %.6f, \"leaves\": %zu}\n",
                std::chrono::duration<double>(t1 - t0).count(),
                std::chrono::duration<double>(t3 - t2).count(),
                size_t(grid->tree().leafCount()));
    return 0;
}
