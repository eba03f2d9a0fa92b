"""The numba kernels of the export, in one module so numba's on-disk cache stays consistent.

(numba's cache is keyed on the source file of each function; kernels that
inline helpers from another file would keep stale machine code when only the
helper's file changes.)  Owns the voxel hash primitives (see
:mod:`vdbflow.export.voxels` for the key layout), the band and interior
rasterization kernels (:mod:`vdbflow.export.rasterize`) and the dilation shell
kernel (:mod:`vdbflow.export.dilate`).  Nothing here allocates without bound:
the callers size every array.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_OFF = 1 << 20
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_E1 = 1.2345678e-6  # ray offsets in (i, j): keeps rays off shared edges and vertices
_E2 = 2.3456789e-6


@numba.njit(cache=True, inline="always")
def _slot(key, bits):
    return np.int64((np.uint64(key) * _GOLD) >> np.uint64(64 - bits))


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
def _band_kernel(pts, vel, tris, band, slot_keys, slot_idx, bits, keys, values, dist2, gen, n, capacity):
    """Per triangle: the voxel centres within ``band`` of it, nearest triangle wins.

    Candidates are limited to the triangle's bounding sphere grown by ``band``
    (a k-interval per (i, j) column) and to the slab ``|n . (p - a)| <= band``.
    The closest point is found from three dot products per voxel: the plane
    projection's barycentrics when inside, else the nearest of the three edges
    (a triangle is convex, so the nearest point of its boundary is then the
    nearest point overall).  Degenerate triangles use the edges only.
    A voxel at exactly ``band`` counts as inside (a relative 1e-10 tolerance
    absorbs rounding).
    """
    b2 = band * band * (1.0 + 1e-10)
    for t in range(tris.shape[0]):
        ia, ib, ic = tris[t, 0], tris[t, 1], tris[t, 2]
        ax, ay, az = pts[ia, 0], pts[ia, 1], pts[ia, 2]
        e0x, e0y, e0z = pts[ib, 0] - ax, pts[ib, 1] - ay, pts[ib, 2] - az
        e1x, e1y, e1z = pts[ic, 0] - ax, pts[ic, 1] - ay, pts[ic, 2] - az
        d00 = e0x * e0x + e0y * e0y + e0z * e0z
        d01 = e0x * e1x + e0y * e1y + e0z * e1z
        d11 = e1x * e1x + e1y * e1y + e1z * e1z
        e2e2 = d00 - 2.0 * d01 + d11
        e0e2 = d01 - d00
        det = d00 * d11 - d01 * d01
        flat = not (det > 1e-12 * max(d00 * d11, 1e-300))
        inv = 0.0 if flat else 1.0 / det
        nx, ny, nz = e0y * e1z - e0z * e1y, e0z * e1x - e0x * e1z, e0x * e1y - e0y * e1x
        nl = math.sqrt(nx * nx + ny * ny + nz * nz)
        if not flat:
            nx, ny, nz = nx / nl, ny / nl, nz / nl
        inv00 = 1.0 / d00 if d00 > 0.0 else 0.0
        inv11 = 1.0 / d11 if d11 > 0.0 else 0.0
        inv22 = 1.0 / e2e2 if e2e2 > 0.0 else 0.0
        # bounding sphere about the centroid, grown by the band
        cx = ax + (e0x + e1x) / 3.0
        cy = ay + (e0y + e1y) / 3.0
        cz = az + (e0z + e1z) / 3.0
        r2 = (ax - cx) ** 2 + (ay - cy) ** 2 + (az - cz) ** 2
        r2 = max(r2, (ax + e0x - cx) ** 2 + (ay + e0y - cy) ** 2 + (az + e0z - cz) ** 2)
        r2 = max(r2, (ax + e1x - cx) ** 2 + (ay + e1y - cy) ** 2 + (az + e1z - cz) ** 2)
        big = math.sqrt(r2) + band
        big2 = big * big
        i0 = int(math.ceil(cx - big))
        i1 = int(math.floor(cx + big))
        j0 = int(math.ceil(cy - big))
        j1 = int(math.floor(cy + big))
        use_slab = (not flat) and abs(nz) > 0.3
        for i in range(i0, i1 + 1):
            dx = i - cx
            for j in range(j0, j1 + 1):
                dy = j - cy
                rem = big2 - dx * dx - dy * dy
                if rem < 0.0:
                    continue
                hk = math.sqrt(rem)
                zlo = cz - hk
                zhi = cz + hk
                if use_slab:
                    sij = nx * (i - ax) + ny * (j - ay)
                    za = az + (-band - sij) / nz
                    zb = az + (band - sij) / nz
                    if za > zb:
                        za, zb = zb, za
                    zlo = max(zlo, za)
                    zhi = min(zhi, zb)
                k0 = int(math.ceil(zlo))
                k1 = int(math.floor(zhi))
                for k in range(k0, k1 + 1):
                    vx, vy, vz = i - ax, j - ay, k - az
                    dp = 0.0
                    if not flat:
                        dp = vx * nx + vy * ny + vz * nz
                        if dp * dp > b2:
                            continue
                    d20 = vx * e0x + vy * e0y + vz * e0z
                    d21 = vx * e1x + vy * e1y + vz * e1z
                    u = 1.0
                    v = 0.0
                    w = 0.0
                    d2 = 0.0
                    inside = False
                    if not flat:
                        v = (d11 * d20 - d01 * d21) * inv
                        w = (d00 * d21 - d01 * d20) * inv
                        u = 1.0 - v - w
                        inside = u >= 0.0 and v >= 0.0 and w >= 0.0
                        d2 = dp * dp
                    if not inside:
                        vv = vx * vx + vy * vy + vz * vz
                        # edge ab
                        s0 = min(max(d20 * inv00, 0.0), 1.0)
                        q0 = vv - 2.0 * s0 * d20 + s0 * s0 * d00
                        # edge ac
                        s1 = min(max(d21 * inv11, 0.0), 1.0)
                        q1 = vv - 2.0 * s1 * d21 + s1 * s1 * d11
                        # edge bc: p - b = v - e0, direction e2 = e1 - e0
                        pe = (d21 - d20) - e0e2
                        s2 = min(max(pe * inv22, 0.0), 1.0)
                        q2 = (vv - 2.0 * d20 + d00) - 2.0 * s2 * pe + s2 * s2 * e2e2
                        if q0 <= q1 and q0 <= q2:
                            u, v, w = 1.0 - s0, s0, 0.0
                        elif q1 <= q2:
                            u, v, w = 1.0 - s1, 0.0, s1
                        else:
                            u, v, w = 0.0, 1.0 - s2, s2
                        # the distance again, from the point itself (no cancellation)
                        rx = vx - v * e0x - w * e1x
                        ry = vy - v * e0y - w * e1y
                        rz = vz - v * e0z - w * e1z
                        d2 = rx * rx + ry * ry + rz * rz
                    if d2 > b2:
                        continue
                    key = _key(i, j, k)
                    idx, new = find_or_insert(slot_keys, slot_idx, bits, key, n)
                    if new:
                        if n >= capacity:
                            return -1
                        keys[n] = key
                        gen[n] = 0
                        n += 1
                    elif d2 >= dist2[idx]:
                        continue
                    dist2[idx] = d2
                    for c in range(3):
                        values[idx, c] = u * vel[ia, c] + v * vel[ib, c] + w * vel[ic, c]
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
