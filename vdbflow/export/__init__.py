"""Motion export: animated triangle meshes -> a sparse, dilated, fixed-transform velocity cache.

The package owns the first half of the pipeline (thesis chapter 4):

* :mod:`.velocity`  -- substep time codes, smooth (cubic Hermite) positions, central differences;
* :mod:`.motion`    -- the plain-numpy input (:class:`MeshMotion`, :func:`array_motion`, :class:`CameraPath`);
* :mod:`.voxels`    -- the sparse voxel hash table;
* :mod:`.rasterize` -- band rasterization (closest surface point, nearest wins) and interior fill;
* :mod:`.dilate`    -- the averaging halo, ``1 + ceil(max|v| dt / H)`` iterations;
* :mod:`.writer`    -- :func:`export_motion`: one ``.vdb`` per substep, manifests, resume, summary;
* :mod:`.motion2d`  -- the 2D path: motion-vector images <-> a planar velocity cache.

The USD side is the adapter's, a layer above: :func:`vdbflow.export_motion`
(:mod:`vdbflow.adapters.usd.export`: the writer plus ``motion.usda``), :func:`vdbflow.stage_motion`,
:func:`vdbflow.camera_path` and :func:`vdbflow.export_stage` (:mod:`vdbflow.adapters.usd.stage`).
This package names nothing above it, not even lazily: those four names, here in vdbflow 0.1,
raise an ImportError saying where they are.

The cache format is ``docs/cache-format.md``; read it back with
:func:`vdbflow.io.manifest.read_manifest`.
"""

from __future__ import annotations

import importlib

_LAZY = {
    "ExportSummary": "writer",
    "MeshMotion": "motion",
    "PrimMotion": "motion",
    "CameraPath": "motion",
    "array_motion": "motion",
    "SampledPoints": "velocity",
    "substep_time_codes": "velocity",
}

__all__ = sorted(_LAZY)

#: the names of vdbflow 0.1's ``vdbflow.export`` that are the USD adapter's: now ``vdbflow.X``
MOVED = ("export_motion", "stage_motion", "camera_path", "export_stage")


def __getattr__(name: str):
    if name in MOVED:  # an ImportError, so that ``from vdbflow.export import X`` shows the message
        raise ImportError(
            f"vdbflow.export.{name} is now vdbflow.{name} (`from vdbflow import {name}`): it belongs to "
            "the USD adapter, vdbflow.adapters.usd, a layer above vdbflow.export"
        )
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module 'vdbflow.export' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_LAZY))
