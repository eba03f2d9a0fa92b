"""The numba kernels of the export, in one module so numba's on-disk cache stays consistent.

(numba's cache is keyed on the source file of each function; kernels that
inline helpers from another file would keep stale machine code when only the
helper's file changes.)  Owns the voxel hash primitives (see
:mod:`vdbflow.export.voxels` for the key layout), the band and interior
rasterization kernels (:mod:`vdbflow.export.rasterize`) and the dilation shell
kernel (:mod:`vdbflow.export.dilate`).  Nothing here allocates without bound:
the callers size every array.

``_cone_max`` (six call sites in the band kernel, once per edge) is called, not IR-inlined:
numba types and compiles an ``inline="always"`` function again at every call site.  The
per-voxel helpers stay IR-inlined: called, the band rasterization ran 1.3-2.7x slower
(docs/advection.md, "What a first run compiles").
"""

from __future__ import annotations

import math

from ..core.jit import numba
import numpy as np

from ..core.keys import KEY_BIAS

# the 21-bit key packing (core/keys.py) inside the kernels: a literal in this file, so numba's
# cache sees it, checked against the one definition
_OFF = 1 << 20
if _OFF != KEY_BIAS:  # pragma: no cover
    raise ImportError("the kernels' key bias differs from core.keys.KEY_BIAS")
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_E1 = 1.2345678e-6  # ray offsets in (i, j): keeps rays off shared edges and vertices
_E2 = 2.3456789e-6


_BLOCK_BITS = np.int64((1 << 42) | (1 << 21) | 3)


@numba.njit(cache=True, inline="always")
def _slot(key, bits):
    # 2x2x4 blocks of voxels share 16 consecutive slots (two cache lines of keys): face
    # neighbours are often in the same block; the block is placed by Fibonacci hashing
    block = key & ~_BLOCK_BITS
    local = (((key >> 42) & 1) << 3) | (((key >> 21) & 1) << 2) | (key & 3)
    return (np.int64((np.uint64(block) * _GOLD) >> np.uint64(64 - (bits - 4))) << 4) | local


@numba.njit(cache=True)
def find(slot_keys, slot_idx, bits, key):
    """Dense index of ``key`` or -1."""
    mask = (1 << bits) - 1
    s = _slot(key, bits)
    while True:
        k = slot_keys[s]
        if k == key:
            return slot_idx[s]
        if k == -1:
            return -1
        s = (s + 1) & mask


@numba.njit(cache=True)
def find_or_insert(slot_keys, slot_idx, bits, key, n):
    """Return ``(index, inserted)``; a new key gets dense index ``n``."""
    mask = (1 << bits) - 1
    s = _slot(key, bits)
    while True:
        k = slot_keys[s]
        if k == key:
            return slot_idx[s], False
        if k == -1:
            slot_keys[s] = key
            slot_idx[s] = n
            return n, True
        s = (s + 1) & mask


@numba.njit(cache=True)
def _rebuild(slot_keys, slot_idx, bits, keys, n):
    slot_keys[:] = -1
    for i in range(n):
        find_or_insert(slot_keys, slot_idx, bits, keys[i], i)


@numba.njit(cache=True, inline="always")
def _key(i, j, k):
    return ((np.int64(i) + _OFF) << 42) | ((np.int64(j) + _OFF) << 21) | (np.int64(k) + _OFF)


@numba.njit(cache=True)
def _segment(px, py, pz, ax, ay, az, bx, by, bz):
    """Closest point on segment ab: parameter t in [0, 1] and squared distance."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    ll = dx * dx + dy * dy + dz * dz
    t = 0.0
    if ll > 0.0:
        t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / ll
        t = min(max(t, 0.0), 1.0)
    qx, qy, qz = ax + t * dx - px, ay + t * dy - py, az + t * dz - pz
    return t, qx * qx + qy * qy + qz * qz


@numba.njit(cache=True)
def closest_point_barycentric(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Barycentric weights ``(u, v, w)`` of the point of triangle abc closest to p.

    Voronoi-region walk over vertices, edges and the face; degenerate
    (zero-area) triangles fall back to the nearest of their three edges.
    """
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 > 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 > 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    e1 = d4 - d3
    e2 = d5 - d6
    if va <= 0.0 and e1 >= 0.0 and e2 >= 0.0 and e1 + e2 > 0.0:
        w = e1 / (e1 + e2)
        return 0.0, 1.0 - w, w
    den = va + vb + vc
    if den > 1e-300 and va >= 0.0 and vb >= 0.0 and vc >= 0.0:
        v = vb / den
        w = vc / den
        return 1.0 - v - w, v, w
    # degenerate triangle: the nearest of the three edges
    t1, s1 = _segment(px, py, pz, ax, ay, az, bx, by, bz)
    t2, s2 = _segment(px, py, pz, ax, ay, az, cx, cy, cz)
    t3, s3 = _segment(px, py, pz, bx, by, bz, cx, cy, cz)
    if s1 <= s2 and s1 <= s3:
        return 1.0 - t1, t1, 0.0
    if s2 <= s3:
        return 1.0 - t2, 0.0, t2
    return 0.0, 1.0 - t3, t3


@numba.njit(cache=True)
def _cone_max(vx, vy, vz, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1):
    """max of d . v over unit d perpendicular to u with d . m0 <= 0 (if has0) and d . m1 <= 0 (if has1).

    The maximum of a linear function over an arc is at the arc's own best
    direction (v's component perpendicular to u) when that lies in the arc,
    else at one of the arc's boundary rays (perpendicular to m0 or m1).
    """
    f = vx * ux + vy * uy + vz * uz
    px, py, pz = vx - f * ux, vy - f * uy, vz - f * uz
    pl = math.sqrt(px * px + py * py + pz * pz)
    if pl <= 1e-300:
        return 0.0
    tol = 1e-9
    if (not has0 or px * m0x + py * m0y + pz * m0z <= tol * pl) and (
        not has1 or px * m1x + py * m1y + pz * m1z <= tol * pl
    ):
        return pl
    best = -1e300
    for which in range(2):
        if which == 0 and not has0:
            continue
        if which == 1 and not has1:
            continue
        mx, my, mz = (m0x, m0y, m0z) if which == 0 else (m1x, m1y, m1z)
        # the boundary rays of this half-plane: +-(u x m), unit
        rx, ry, rz = uy * mz - uz * my, uz * mx - ux * mz, ux * my - uy * mx
        rl = math.sqrt(rx * rx + ry * ry + rz * rz)
        if rl <= 1e-300:
            continue
        rx, ry, rz = rx / rl, ry / rl, rz / rl
        for sgn in (1.0, -1.0):
            dx, dy, dz = sgn * rx, sgn * ry, sgn * rz
            ok0 = (not has0) or dx * m0x + dy * m0y + dz * m0z <= tol * math.sqrt(m0x * m0x + m0y * m0y + m0z * m0z)
            ok1 = (not has1) or dx * m1x + dy * m1y + dz * m1z <= tol * math.sqrt(m1x * m1x + m1y * m1y + m1z * m1z)
            if ok0 and ok1:
                best = max(best, dx * vx + dy * vy + dz * vz)
    return best


@numba.njit(cache=True, inline="always")
def _claim(slot_keys, slot_idx, bits, keys, dist2, gen, n, capacity, key, d2):
    """Claim voxel ``key`` for a feature at squared distance ``d2`` (nearest wins): returns
    ``(row, count)``, the row whose values the caller then writes, or -1 when the voxel keeps a
    nearer feature's values, and the new count, or -1 when the table is out of room."""
    idx, new = find_or_insert(slot_keys, slot_idx, bits, key, n)
    if new:
        if n >= capacity:
            return -1, -1
        keys[n] = key
        gen[n] = 0
        n += 1
    elif d2 >= dist2[idx]:
        return -1, n
    dist2[idx] = d2
    return idx, n


@numba.njit(cache=True, inline="always")
def _vat(vel, grad, pts, ia, x, y, z, c):
    """Component ``c`` of vertex ``ia``'s first-order velocity at index position (x, y, z):
    ``vel[ia] + grad[ia] @ ((x, y, z) - pts[ia])``."""
    return (
        vel[ia, c]
        + grad[ia, c, 0] * (x - pts[ia, 0])
        + grad[ia, c, 1] * (y - pts[ia, 1])
        + grad[ia, c, 2] * (z - pts[ia, 2])
    )


@numba.njit(cache=True, inline="always")
def _vel(vel, grad, pts, lin, ia, x, y, z, c):
    """Component ``c`` of the velocity vertex ``ia`` gives a voxel at index position (x, y, z):
    first order (:func:`_vat`) when ``lin``, else the vertex's own ``vel[ia, c]``."""
    if lin:
        return _vat(vel, grad, pts, ia, x, y, z, c)
    return vel[ia, c]


@numba.njit(cache=True, inline="always")
def _clip(lo, hi, a, b):
    """Intersect [lo, hi] with {s : a + b s >= 0}."""
    if b > 1e-14:
        lo = max(lo, -a / b)
    elif b < -1e-14:
        hi = min(hi, -a / b)
    elif a < 0.0:
        hi = lo - 1.0
    return lo, hi


@numba.njit(cache=True)
def _band_features_kernel(
    pts,
    vel,
    grad,
    tris,
    edges,
    opp,
    verts,
    nbr_ptr,
    nbr,
    band,
    slot_keys,
    slot_idx,
    bits,
    keys,
    values,
    dist2,
    gen,
    n,
    capacity,
):
    """Band voxels of a mesh as the union of its features (nearest wins).

    The distance from a point to a triangle mesh is the least of: its distance
    to a face whose orthogonal projection of the point falls inside the face,
    to an edge whose projection falls on the segment, and to a vertex.  Each
    feature's reach (a prism, a cylinder, a sphere of radius ``band``) is
    enumerated exactly per (i, j) column as a k-interval, so nearly every
    voxel visited is inside the band.  Faces first, then edges, then vertices;
    an exact tie keeps the earlier feature.  A vertex only counts where every
    incident edge leads away from the point (``(p - v) . (w - v) <= 0``):
    elsewhere an edge is strictly nearer, so the vertex is skipped before any
    table access.  ``nbr[nbr_ptr[m]:nbr_ptr[m + 1]]`` are the neighbours of ``verts[m]``.
    Likewise an edge only counts where the point lies on the outer side of the
    edge within each adjacent face (``opp[e]``: the faces' third vertices, -1
    for none): on the inner side that face is strictly nearer.
    """
    b = band
    b2 = band * band * (1.0 + 1e-10)
    # -- faces --------------------------------------------------------------------------
    lin = grad.shape[0] > 0
    for t in range(tris.shape[0]):
        ia, ib, ic = tris[t, 0], tris[t, 1], tris[t, 2]
        ax, ay, az = pts[ia, 0], pts[ia, 1], pts[ia, 2]
        e0x, e0y, e0z = pts[ib, 0] - ax, pts[ib, 1] - ay, pts[ib, 2] - az
        e1x, e1y, e1z = pts[ic, 0] - ax, pts[ic, 1] - ay, pts[ic, 2] - az
        d00 = e0x * e0x + e0y * e0y + e0z * e0z
        d01 = e0x * e1x + e0y * e1y + e0z * e1z
        d11 = e1x * e1x + e1y * e1y + e1z * e1z
        det = d00 * d11 - d01 * d01
        if not (det > 1e-12 * max(d00 * d11, 1e-300)):
            continue
        inv = 1.0 / det
        nx, ny, nz = e0y * e1z - e0z * e1y, e0z * e1x - e0x * e1z, e0x * e1y - e0y * e1x
        nl = math.sqrt(nx * nx + ny * ny + nz * nz)
        nx, ny, nz = nx / nl, ny / nl, nz / nl
        # barycentric v, w of the projection of (i, j, k) are linear in s = k - az:
        # v = v0 + s * vs, with d20 = q0.e0 + s e0z, d21 = q0.e1 + s e1z
        vsz = (d11 * e0z - d01 * e1z) * inv
        wsz = (d00 * e1z - d01 * e0z) * inv
        bx_, by_ = ax + e0x, ay + e0y
        cx_, cy_ = ax + e1x, ay + e1y
        ox, oy = b * abs(nx), b * abs(ny)
        i0 = int(math.ceil(min(ax, bx_, cx_) - ox))
        i1 = int(math.floor(max(ax, bx_, cx_) + ox))
        j0 = int(math.ceil(min(ay, by_, cy_) - oy))
        j1 = int(math.floor(max(ay, by_, cy_) + oy))
        zmin = min(az, az + e0z, az + e1z) - b
        zmax = max(az, az + e0z, az + e1z) + b
        for i in range(i0, i1 + 1):
            qx = i - ax
            for j in range(j0, j1 + 1):
                qy = j - ay
                slo, shi = zmin - az, zmax - az
                # slab |n.(q0 + s z)| <= b
                sp = nx * qx + ny * qy
                slo, shi = _clip(slo, shi, b - sp, -nz)
                slo, shi = _clip(slo, shi, b + sp, nz)
                # inside the triangle: v >= 0, w >= 0, 1 - v - w >= 0
                d20 = qx * e0x + qy * e0y
                d21 = qx * e1x + qy * e1y
                v0 = (d11 * d20 - d01 * d21) * inv
                w0 = (d00 * d21 - d01 * d20) * inv
                slo, shi = _clip(slo, shi, v0, vsz)
                slo, shi = _clip(slo, shi, w0, wsz)
                slo, shi = _clip(slo, shi, 1.0 - v0 - w0, -vsz - wsz)
                k0 = int(math.ceil(slo + az))
                k1 = int(math.floor(shi + az))
                for k in range(k0, k1 + 1):
                    s = k - az
                    v = v0 + s * vsz
                    w = w0 + s * wsz
                    u = 1.0 - v - w
                    if u < 0.0 or v < 0.0 or w < 0.0:
                        continue
                    dp = sp + nz * s
                    d2 = dp * dp
                    if d2 > b2:
                        continue
                    idx, n = _claim(slot_keys, slot_idx, bits, keys, dist2, gen, n, capacity, _key(i, j, k), d2)
                    if n < 0:
                        return -1
                    if idx >= 0:
                        for c in range(3):
                            values[idx, c] = (
                                u * _vel(vel, grad, pts, lin, ia, i, j, k, c)
                                + v * _vel(vel, grad, pts, lin, ib, i, j, k, c)
                                + w * _vel(vel, grad, pts, lin, ic, i, j, k, c)
                            )
    # -- edges ---------------------------------------------------------------------------
    for e in range(edges.shape[0]):
        ia, ib = edges[e, 0], edges[e, 1]
        ax, ay, az = pts[ia, 0], pts[ia, 1], pts[ia, 2]
        ex, ey, ez = pts[ib, 0] - ax, pts[ib, 1] - ay, pts[ib, 2] - az
        ll = ex * ex + ey * ey + ez * ez
        if not (ll > 1e-24):
            continue
        el = math.sqrt(ll)
        ux, uy, uz = ex / el, ey / el, ez / el
        # in-plane inward normals of the edge in its (up to two) faces
        m0x = m0y = m0z = m1x = m1y = m1z = 0.0
        c0 = opp[e, 0]
        c1 = opp[e, 1]
        if c0 >= 0:
            fx, fy, fz = pts[c0, 0] - ax, pts[c0, 1] - ay, pts[c0, 2] - az
            f = fx * ux + fy * uy + fz * uz
            m0x, m0y, m0z = fx - f * ux, fy - f * uy, fz - f * uz
            if m0x * m0x + m0y * m0y + m0z * m0z <= 1e-12 * ll:  # a sliver face prunes nothing
                m0x = m0y = m0z = 0.0
        if c1 >= 0:
            fx, fy, fz = pts[c1, 0] - ax, pts[c1, 1] - ay, pts[c1, 2] - az
            f = fx * ux + fy * uy + fz * uz
            m1x, m1y, m1z = fx - f * ux, fy - f * uy, fz - f * uz
            if m1x * m1x + m1y * m1y + m1z * m1z <= 1e-12 * ll:
                m1x = m1y = m1z = 0.0
        # the voxels that can take their value from this edge lie in the segment swept by the
        # part of the radius-b disc on the outer side of both faces (a cone C): bound it per axis
        has0 = (m0x != 0.0) or (m0y != 0.0) or (m0z != 0.0)
        has1 = (m1x != 0.0) or (m1y != 0.0) or (m1z != 0.0)
        xhi = b * max(0.0, _cone_max(1.0, 0.0, 0.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        xlo = -b * max(0.0, _cone_max(-1.0, 0.0, 0.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        yhi = b * max(0.0, _cone_max(0.0, 1.0, 0.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        ylo = -b * max(0.0, _cone_max(0.0, -1.0, 0.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        zhi = b * max(0.0, _cone_max(0.0, 0.0, 1.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        zlo = -b * max(0.0, _cone_max(0.0, 0.0, -1.0, ux, uy, uz, m0x, m0y, m0z, m1x, m1y, m1z, has0, has1))
        pad = 1e-9 * (1.0 + b)
        i0 = int(math.ceil(min(ax, ax + ex) + xlo - pad))
        i1 = int(math.floor(max(ax, ax + ex) + xhi + pad))
        j0 = int(math.ceil(min(ay, ay + ey) + ylo - pad))
        j1 = int(math.floor(max(ay, ay + ey) + yhi + pad))
        zb0 = min(0.0, ez) + zlo - pad
        zb1 = max(0.0, ez) + zhi + pad
        qa = 1.0 - uz * uz
        exy = ex * ex + ey * ey
        inv_exy = 1.0 / exy if exy > 1e-24 else 0.0
        for i in range(i0, i1 + 1):
            qx = i - ax
            for j in range(j0, j1 + 1):
                qy = j - ay
                # cheap rejection: the column must pass within b of the segment's xy shadow
                tx = min(max((qx * ex + qy * ey) * inv_exy, 0.0), 1.0)
                rx, ry = qx - tx * ex, qy - tx * ey
                if rx * rx + ry * ry > b2:
                    continue
                p0 = qx * ux + qy * uy  # (q0 . u), q0 = (qx, qy, 0)
                # projection parameter along the edge, t * el = p0 + s uz in [0, el]
                slo, shi = zb0, zb1
                slo, shi = _clip(slo, shi, p0, uz)
                slo, shi = _clip(slo, shi, el - p0, -uz)
                # outer side of both faces: -(m . (qx, qy, s)) >= 0 (with a hair of slack)
                if has0:
                    slo, shi = _clip(slo, shi, 1e-9 - (m0x * qx + m0y * qy), -m0z)
                if has1:
                    slo, shi = _clip(slo, shi, 1e-9 - (m1x * qx + m1y * qy), -m1z)
                if slo > shi:
                    continue
                # squared distance to the line: qa s^2 + qb s + qc <= b^2
                qb = -2.0 * uz * p0
                qc = qx * qx + qy * qy - p0 * p0 - b * b
                if qa > 1e-12:
                    disc = qb * qb - 4.0 * qa * qc
                    if disc < 0.0:
                        continue
                    r = math.sqrt(disc)
                    slo = max(slo, (-qb - r) / (2.0 * qa))
                    shi = min(shi, (-qb + r) / (2.0 * qa))
                elif qc > 1e-12:
                    continue
                k0 = int(math.ceil(slo + az))
                k1 = int(math.floor(shi + az))
                for k in range(k0, k1 + 1):
                    s = k - az
                    tl = p0 + s * uz
                    if tl < 0.0 or tl > el:
                        continue
                    d2 = qx * qx + qy * qy + s * s - tl * tl
                    if d2 < 0.0:
                        d2 = 0.0
                    if d2 > b2:
                        continue
                    if qx * m0x + qy * m0y + s * m0z > 0.0 or qx * m1x + qy * m1y + s * m1z > 0.0:
                        continue
                    t = tl / el
                    idx, n = _claim(slot_keys, slot_idx, bits, keys, dist2, gen, n, capacity, _key(i, j, k), d2)
                    if n < 0:
                        return -1
                    if idx >= 0:
                        for c in range(3):
                            values[idx, c] = (1.0 - t) * _vel(vel, grad, pts, lin, ia, i, j, k, c) + t * _vel(
                                vel, grad, pts, lin, ib, i, j, k, c
                            )
    # -- vertices ------------------------------------------------------------------------
    for m in range(verts.shape[0]):
        ia = verts[m]
        ax, ay, az = pts[ia, 0], pts[ia, 1], pts[ia, 2]
        i0 = int(math.ceil(ax - b))
        i1 = int(math.floor(ax + b))
        j0 = int(math.ceil(ay - b))
        j1 = int(math.floor(ay + b))
        for i in range(i0, i1 + 1):
            qx = i - ax
            for j in range(j0, j1 + 1):
                qy = j - ay
                rem = b2 - qx * qx - qy * qy
                if rem < 0.0:
                    continue
                h = math.sqrt(rem)
                slo, shi = -h, h
                # inside the vertex's region: (qx, qy, s) . (w - v) <= 0 for every neighbour w
                for q in range(nbr_ptr[m], nbr_ptr[m + 1]):
                    w = nbr[q]
                    wx, wy, wz = pts[w, 0] - ax, pts[w, 1] - ay, pts[w, 2] - az
                    slo, shi = _clip(slo, shi, 1e-9 - (qx * wx + qy * wy), -wz)
                if slo > shi:
                    continue
                k0 = int(math.ceil(az + slo))
                k1 = int(math.floor(az + shi))
                for k in range(k0, k1 + 1):
                    s = k - az
                    d2 = qx * qx + qy * qy + s * s
                    if d2 > b2:
                        continue
                    away = True
                    for q in range(nbr_ptr[m], nbr_ptr[m + 1]):
                        w = nbr[q]
                        if qx * (pts[w, 0] - ax) + qy * (pts[w, 1] - ay) + s * (pts[w, 2] - az) > 0.0:
                            away = False
                            break
                    if not away:
                        continue
                    idx, n = _claim(slot_keys, slot_idx, bits, keys, dist2, gen, n, capacity, _key(i, j, k), d2)
                    if n < 0:
                        return -1
                    if idx >= 0:
                        for c in range(3):
                            values[idx, c] = _vel(vel, grad, pts, lin, ia, i, j, k, c)
    return n


@numba.njit(cache=True)
def _hits(pts, vel, tris, count_only, col, zs, vs):
    h = 0
    for t in range(tris.shape[0]):
        ia, ib, ic = tris[t, 0], tris[t, 1], tris[t, 2]
        ax, ay = pts[ia, 0], pts[ia, 1]
        bx, by = pts[ib, 0], pts[ib, 1]
        cx, cy = pts[ic, 0], pts[ic, 1]
        det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
        if det == 0.0:
            continue
        i0 = int(math.ceil(min(ax, bx, cx) - _E1))
        i1 = int(math.floor(max(ax, bx, cx) - _E1))
        j0 = int(math.ceil(min(ay, by, cy) - _E2))
        j1 = int(math.floor(max(ay, by, cy) - _E2))
        for i in range(i0, i1 + 1):
            x = i + _E1
            for j in range(j0, j1 + 1):
                y = j + _E2
                v = ((x - ax) * (cy - ay) - (cx - ax) * (y - ay)) / det
                w = ((bx - ax) * (y - ay) - (x - ax) * (by - ay)) / det
                u = 1.0 - v - w
                if u < 0.0 or v < 0.0 or w < 0.0:
                    continue
                if not count_only:
                    col[h] = _key(i, j, 0)
                    zs[h] = u * pts[ia, 2] + v * pts[ib, 2] + w * pts[ic, 2]
                    for c in range(3):
                        vs[h, c] = u * vel[ia, c] + v * vel[ib, c] + w * vel[ic, c]
                h += 1
    return h


@numba.njit(cache=True)
def _fill_kernel(order, col, zs, vs, slot_keys, slot_idx, bits, keys, values, dist2, gen, n, capacity):
    m = order.shape[0]
    a = 0
    while a < m:
        b = a
        c0 = col[order[a]]
        while b < m and col[order[b]] == c0:
            b += 1
        # hits a..b-1 of one column, sorted by z: even-odd pairs are inside spans
        p = a
        while p + 1 < b:
            h0, h1 = order[p], order[p + 1]
            z0, z1 = zs[h0], zs[h1]
            k0 = int(math.ceil(z0))
            k1 = int(math.floor(z1))
            for k in range(k0, k1 + 1):
                key = c0 + np.int64(k)
                idx, new = find_or_insert(slot_keys, slot_idx, bits, key, n)
                if not new:
                    continue
                if n >= capacity:
                    return -1
                f = 0.0 if z1 <= z0 else (k - z0) / (z1 - z0)
                keys[n] = key
                gen[n] = 0
                dist2[n] = np.inf
                for c in range(3):
                    values[n, c] = (1.0 - f) * vs[h0, c] + f * vs[h1, c]
                n += 1
            p += 2
        a = b
    return n


@numba.njit(cache=True)
def _shell(front_lo, front_hi, steps, slot_keys, slot_idx, bits, keys, values, count, gen, g, n, capacity):
    """One iteration over dense indices front_lo..front_hi-1; new voxels get generation g.

    ``count`` accumulates, per new voxel, how many active neighbours were summed.
    """
    start = n
    for m in range(front_lo, front_hi):
        km = keys[m]
        for s in range(6):
            key = km + steps[s]
            idx, new = find_or_insert(slot_keys, slot_idx, bits, key, n)
            if new:
                if n >= capacity:
                    return -1
                keys[n] = key
                gen[n] = g
                count[n] = 1.0
                values[n, 0] = values[m, 0]
                values[n, 1] = values[m, 1]
                values[n, 2] = values[m, 2]
                n += 1
            elif gen[idx] == g:
                count[idx] += 1.0
                values[idx, 0] += values[m, 0]
                values[idx, 1] += values[m, 1]
                values[idx, 2] += values[m, 2]
    for q in range(start, n):
        c = count[q]
        values[q, 0] /= c
        values[q, 1] /= c
        values[q, 2] /= c
    return n


_LEAF_BITS = np.int64((7 << 42) | (7 << 21) | 7)


@numba.njit(cache=True)
def _leaf_keys(keys, n):
    """Sorted unique leaf keys of the first ``n`` voxel keys (low 3 bits of each axis cleared)."""
    lk = keys[:n] & ~_LEAF_BITS
    return np.unique(lk)


@numba.njit(cache=True)
def _fill_atlas(keys, values, n, leaves, leaf_values, leaf_masks):
    """Scatter voxels into the leaf atlas of the sorted unique ``leaves``."""
    for q in range(n):
        key = keys[q]
        li = np.searchsorted(leaves, key & ~_LEAF_BITS)
        x = (key >> 42) & 7
        y = (key >> 21) & 7
        z = key & 7
        leaf_masks[li, x, y, z] = True
        leaf_values[li, x, y, z, 0] = values[q, 0]
        leaf_values[li, x, y, z, 1] = values[q, 1]
        leaf_values[li, x, y, z, 2] = values[q, 2]


# -- per-vertex velocity gradients (rasterize.velocity_gradients) ------------------------------------
# numpy's arithmetic, one face at a time and in numpy's order (sums of three from 0.0, np.cross's
# products), so the result is bit for bit that of the array expressions; the 3x3 products stay numpy's.


@numba.njit(cache=True)
def _face_gradient_terms(p, v, tris, D, R, area2, kept):
    """Per face with area, ``D = [dv1 dv2 w]`` and ``R = [e2 x n; n x e1; e1 x e2] / det`` (each (3, 3),
    written at the face's row among the kept ones), its doubled area and its index; returns the count."""
    m = 0
    for f in range(tris.shape[0]):
        i0, i1, i2 = tris[f, 0], tris[f, 1], tris[f, 2]
        e1x, e1y, e1z = p[i1, 0] - p[i0, 0], p[i1, 1] - p[i0, 1], p[i1, 2] - p[i0, 2]
        e2x, e2y, e2z = p[i2, 0] - p[i0, 0], p[i2, 1] - p[i0, 1], p[i2, 2] - p[i0, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        a2 = math.sqrt(0.0 + nx * nx + ny * ny + nz * nz)
        g11 = 0.0 + e1x * e1x + e1y * e1y + e1z * e1z
        g22 = 0.0 + e2x * e2x + e2y * e2y + e2z * e2z
        if not a2 > 1e-12 * math.sqrt(max(g11 * g22, 1e-300)):
            continue
        d1x, d1y, d1z = v[i1, 0] - v[i0, 0], v[i1, 1] - v[i0, 1], v[i1, 2] - v[i0, 2]
        d2x, d2y, d2z = v[i2, 0] - v[i0, 0], v[i2, 1] - v[i0, 1], v[i2, 2] - v[i0, 2]
        ux, uy, uz = nx / a2, ny / a2, nz / a2
        g12 = 0.0 + e1x * e2x + e1y * e2y + e1z * e2z
        r1 = -(0.0 + ux * d1x + uy * d1y + uz * d1z)
        r2 = -(0.0 + ux * d2x + uy * d2y + uz * d2z)
        det = g11 * g22 - g12 * g12
        al = (g22 * r1 - g12 * r2) / det
        be = (g11 * r2 - g12 * r1) / det
        # rows: e2 x n, n x e1, e1 x e2 (np.cross: a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)
        q0x, q0y, q0z = e2y * uz - e2z * uy, e2z * ux - e2x * uz, e2x * uy - e2y * ux
        q1x, q1y, q1z = uy * e1z - uz * e1y, uz * e1x - ux * e1z, ux * e1y - uy * e1x
        dt = 0.0 + e1x * q0x + e1y * q0y + e1z * q0z
        R[m, 0, 0], R[m, 0, 1], R[m, 0, 2] = q0x / dt, q0y / dt, q0z / dt
        R[m, 1, 0], R[m, 1, 1], R[m, 1, 2] = q1x / dt, q1y / dt, q1z / dt
        R[m, 2, 0], R[m, 2, 1], R[m, 2, 2] = nx / dt, ny / dt, nz / dt
        D[m, 0, 0], D[m, 0, 1], D[m, 0, 2] = d1x, d2x, al * e1x + be * e2x
        D[m, 1, 0], D[m, 1, 1], D[m, 1, 2] = d1y, d2y, al * e1y + be * e2y
        D[m, 2, 0], D[m, 2, 1], D[m, 2, 2] = d1z, d2z, al * e1z + be * e2z
        area2[m] = a2
        kept[m] = f
        m += 1
    return m


@numba.njit(cache=True)
def _vertex_gradient_means(tris, kept, J, area2, grad):
    """The area-weighted mean of each vertex's faces' ``J`` into ``grad`` (N, 3, 3), summed as
    ``np.bincount`` sums (corner 0 of every face, then corner 1, then 2); zero without faces."""
    n = grad.shape[0]
    a = np.zeros(n)
    acc = np.zeros((n, 9))
    m = kept.shape[0]
    for c in range(3):
        for r in range(m):
            vtx = tris[kept[r], c]
            a[vtx] += area2[r]
            for q in range(9):
                acc[vtx, q] += area2[r] * J[r, q // 3, q % 3]
    for vtx in range(n):
        for q in range(9):
            grad[vtx, q // 3, q % 3] = acc[vtx, q] / a[vtx] if a[vtx] > 0 else acc[vtx, q]
