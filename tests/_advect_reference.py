"""Slow, obvious reference implementations for the sampler and integrator tests.

One voxel at a time through a dict: the tree semantics (leaf values active or
not, active tiles, background) written out plainly, OpenVDB's BoxSampler
formula, and OpenVDB's VelocityIntegrator schemes.
"""

from __future__ import annotations

import numpy as np


class DictGrid:
    """voxel -> (value, active) for leaf voxels; tiles as (origin, size, value)."""

    def __init__(self, grid):
        self.bg = np.asarray(grid.background, np.float64)
        self.vox = {}
        for l, o in enumerate(grid.leaf_origins.tolist()):
            vals = grid.leaf_values[l]
            mask = grid.leaf_masks[l]
            for x in range(8):
                for y in range(8):
                    for z in range(8):
                        self.vox[(o[0] + x, o[1] + y, o[2] + z)] = (
                            np.asarray(vals[x, y, z], np.float64),
                            bool(mask[x, y, z]),
                        )
        self.tiles = [
            (np.asarray(o), int(s), np.asarray(v, np.float64))
            for o, s, v in zip(grid.tile_origins, grid.tile_sizes, grid.tile_values)
        ]
        self.transform = grid.transform

    def get(self, ijk):
        if ijk in self.vox:
            return self.vox[ijk]
        for o, s, v in self.tiles:
            if all(o[a] <= ijk[a] < o[a] + s for a in range(3)):
                return v, True
        return self.bg, False


def sample_ref(dg: DictGrid, xyz_ws, method="trilinear"):
    p = dg.transform.world_to_index(np.asarray(xyz_ws, np.float64))
    out, inside = [], []
    for x in p:
        i0 = np.floor(x).astype(int)
        u = x - i0
        vals, acts, wts = [], [], []
        for a in (0, 1):
            for b in (0, 1):
                for c in (0, 1):
                    v, act = dg.get((i0[0] + a, i0[1] + b, i0[2] + c))
                    vals.append(v)
                    acts.append(act)
                    wts.append((u[0] if a else 1 - u[0]) * (u[1] if b else 1 - u[1]) * (u[2] if c else 1 - u[2]))
        vals, wts, acts = np.array(vals), np.array(wts), np.array(acts)
        if method == "active" and acts.any() and wts[acts].sum() > 0:
            out.append((wts[acts, None] * vals.reshape(8, -1)[acts]).sum(0) / wts[acts].sum())
        else:
            out.append((wts[:, None] * vals.reshape(8, -1)).sum(0))
        inside.append(acts.any())
    out = np.array(out)
    if out.shape[1] == 1:
        out = out[:, 0]
    return out, np.array(inside)


def advect_ref(dg: DictGrid, xyz_ws, dt, steps, order, method="trilinear"):
    """OpenVDB VelocityIntegrator schemes, in world space, float64."""
    x = np.array(xyz_ws, np.float64)

    def v(p):
        return sample_ref(dg, p, method)[0]

    for _ in range(steps):
        k1 = v(x)
        if order == 1:
            x = x + dt * k1
        elif order == 2:
            x = x + dt * v(x + 0.5 * dt * k1)
        elif order == 3:
            k2 = v(x + 0.5 * dt * k1)
            k3 = v(x + dt * (2 * k2 - k1))
            x = x + dt * (k1 + 4 * k2 + k3) / 6
        else:
            k2 = v(x + 0.5 * dt * k1)
            k3 = v(x + 0.5 * dt * k2)
            k4 = v(x + dt * k3)
            x = x + dt * (k1 + 2 * (k2 + k3) + k4) / 6
    return x
