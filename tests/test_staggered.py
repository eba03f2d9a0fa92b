"""Staggered (MAC) velocity grids (issue 12.6): ``class=staggered`` grids are sampled as OpenVDB's
``StaggeredBoxSampler`` does (component c trilinear at the index position + 0.5 along c), and advected
points agree with OpenVDB's C++ ``PointAdvect<Vec3fGrid, Points, true>`` to 1e-5."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import vdbflow
from vdbflow.core.grid import SparseGrid
from vdbflow.core.transform import Transform

ROOT = Path(__file__).resolve().parents[1]


def _staggered_grid(rng, *, half=6, voxel=0.25, origin=(0.3, -0.2, 0.1)):
    r = np.arange(-half, half + 1)
    ijk = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    vals = rng.uniform(-1.0, 1.0, (len(ijk), 3)).astype(np.float32)
    g = SparseGrid.from_coords(
        ijk,
        vals,
        transform=Transform.uniform(voxel, origin),
        name="vel",
        grid_class="staggered",
        vector_type="contravariant relative",
    )
    return g, ijk, vals


def _box(ijk, vals, comp, p):
    """Trilinear interpolation of component ``comp`` at index positions ``p`` (N, 3), background 0."""
    table = {tuple(c): v[comp] for c, v in zip(ijk.tolist(), vals.astype(np.float64))}
    out = np.zeros(len(p))
    for n, q in enumerate(p):
        i0 = np.floor(q).astype(int)
        f = q - i0
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    w = (f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dz else 1 - f[2])
                    out[n] += w * table.get((i0[0] + dx, i0[1] + dy, i0[2] + dz), 0.0)
    return out


def test_staggered_sampling_is_openvdbs_staggered_box_sampler(rng):
    g, ijk, vals = _staggered_grid(rng)
    p_is = rng.uniform(-5.0, 5.0, (200, 3))
    got, inside = vdbflow.sample(g, g.transform.index_to_world(p_is))
    want = np.stack([_box(ijk, vals, c, p_is + 0.5 * np.eye(3)[c]) for c in range(3)], axis=1)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert inside.all()
    # the same values as a collocated grid would differ: the check above can fail
    plain = g.replace(grid_class="unknown")
    assert np.abs(vdbflow.sample(plain, g.transform.index_to_world(p_is))[0] - want).max() > 0.05


@pytest.fixture(scope="module")
def peer():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _peer
    finally:
        sys.path.pop(0)
    return _peer.build_peer("point_advect")  # OpenVDB's C++ (Debian's libopenvdb-dev), built once


@pytest.mark.parametrize("order", [1, 2, 4])
def test_staggered_advection_matches_openvdb_point_advect(tmp_path, rng, peer, order):
    g, ijk, vals = _staggered_grid(rng)
    pts = g.transform.index_to_world(rng.uniform(-3.0, 3.0, (64, 3)))
    dt, steps = 0.05, 8
    m = g.transform.matrix.astype(np.float64)
    blob = (
        struct.pack("<4if", len(ijk), len(pts), order, steps, dt)
        + m.astype("<f8").tobytes()
        + ijk.astype("<i4").tobytes()
        + vals.astype("<f4").tobytes()
        + pts.astype("<f8").tobytes()
    )
    (tmp_path / "in.bin").write_bytes(blob)
    subprocess.run(
        [str(peer), str(tmp_path / "in.bin"), str(tmp_path / "out.bin"), "staggered"], check=True, capture_output=True
    )
    theirs = np.frombuffer((tmp_path / "out.bin").read_bytes(), "<f4").reshape(-1, 3).astype(np.float64)
    ours = vdbflow.advect_points(g, pts, dt, steps, order=order)
    np.testing.assert_allclose(ours, theirs, atol=1e-5)
    moved = np.abs(ours - pts).max()
    assert moved > 0.01  # the points really moved
    # and not as a collocated grid would move them
    plain = vdbflow.advect_points(g.replace(grid_class="unknown"), pts, dt, steps, order=order)
    assert np.abs(plain - theirs).max() > 1e-3
