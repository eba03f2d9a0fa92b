"""``vdbflow index``: a motion cache manifest for an existing VDB sequence (Houdini, a pyro/FLIP
simulation, Blender mantaflow), so ``advect`` reads it like an exported cache.

Owns :func:`index_sequence`. The files stay where they are and are only read; ``motion.json`` and
``motion.usda`` are written into the cache folder (by default the files' own folder; with ``out``
anywhere else, e.g. beside a simulation folder another department owns and nobody may write to). The
manifests name the files relative to the cache folder, with ``..`` where they lie outside it
(``../../sim/vel.0001.vdb``; ``motion.json`` then says ``"external_files": true``): the two folders
can move together, and no absolute path is written. The grid is ``--grid`` or the first of ``vel``, ``velocity``,
``v`` present, or the file's only vec3 grid; Houdini's split ``vel.x``/``vel.y``/``vel.z`` scalar grids
count as one vector field. The first file's transform is the sequence's; files whose transform differs
by whole voxels are re-indexed (DESIGN.md's stable index), others are refused unless ``resample``
(then the manifest says ``"resample": true`` and every reader resamples them).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from ..core.errors import SequenceError, UsageError
from ..io.manifest import Manifest, Sample, write_manifest
from ..io.patterns import find_sequence

VELOCITY_NAMES = ("vel", "velocity", "v")


def _grid_name(path: Path, grid: str | None) -> str:
    from ..io.vdb import read_header

    headers = read_header(path)
    names = [h.name for h in headers]
    vec = [h.name for h in headers if h.value_type in ("vec3s", "vec3d")]

    def split(n):
        return all(f"{n}.{c}" in names for c in "xyz")

    if grid is not None:
        if grid in names or split(grid):
            return grid
        raise SequenceError(f"{path}: no grid named {grid!r} (grids: {names})")
    for n in VELOCITY_NAMES:
        if n in vec or split(n):
            return n
    if len(vec) == 1:
        return vec[0]
    raise SequenceError(f"{path}: no velocity grid found (grids: {names}); name it with --grid")


def index_sequence(
    pattern,
    out=None,
    *,
    fps: float,
    substeps: int = 1,
    grid: str | None = None,
    resample: bool = False,
    write_usd: bool = True,
    meters_per_unit: float = 1.0,
    up_axis: str = "Y",
) -> Manifest:
    """Write ``motion.json`` (and ``motion.usda``) for the VDB sequence ``pattern``; returns the manifest.

    Parameters
    ----------
    pattern : str
        A file pattern with one frame token (see :mod:`vdbflow.io.patterns`).
    out : path, optional
        The cache folder for the manifests; default the files' folder. Elsewhere, the manifests name
        the files relative to it through ``..`` (the files' folder is never written to).
    fps : float
        Frames per second; time code ``tc`` is at ``tc / fps`` seconds.
    substeps : int
        Samples per frame: every file's time code must be ``frame + k / substeps``.
    grid : str, optional
        The velocity grid's name (default: see the module docstring).
    resample : bool
        Accept files whose transform is not a whole-voxel shift of the first file's.
    meters_per_unit, up_axis : float, str
        The stage metrics of the scene the simulation ran in (a VDB file does not say them; default
        1 m per unit, Y up), written to both manifests.
    """
    from ..field.sequence import MotionSequence

    fps = float(fps)
    n = int(substeps)
    if not (math.isfinite(fps) and fps > 0) or n < 1:
        raise UsageError(f"fps must be positive and substeps at least 1 (got {fps}, {substeps})")
    files = find_sequence(pattern, substeps=n)
    name = _grid_name(files[0].path, grid)
    cache = Path(out).absolute() if out is not None else files[0].path.parent.absolute()
    samples = []
    for f in files:
        rel = os.path.relpath(f.path.absolute(), cache)  # leaves the folder ("../sim/...") for files elsewhere
        frame = math.floor(f.time_code + 1e-9)
        sub = round((f.time_code - frame) * n)
        if sub == n:
            frame, sub = frame + 1, 0
        if abs(frame + sub / n - f.time_code) > 1e-6:
            raise SequenceError(f"{f.path}: frame {f.number:g} is not on the substep grid of --substeps {n}")
        samples.append(
            Sample(
                time=f.time_code / fps,
                time_code=f.time_code,
                frame=frame,
                substep=sub,
                file=Path(rel).as_posix(),
                path=f.path.absolute(),
            )
        )
    seq = MotionSequence.from_files([s.path for s in samples], [s.time for s in samples], grid=name, resample=resample)
    xf = seq.transform
    vs = np.asarray(xf.voxel_size, np.float64)
    extra = {"source": str(pattern), "space": "world"}
    if any(s.file.split("/")[0] == ".." for s in samples):
        extra["external_files"] = True  # the files stay where they are, maybe read-only: see read_manifest
    if resample and any(o is None for o in seq.offsets):
        extra["resample"] = True
    man = Manifest(
        cache_dir=cache,
        grid=name,
        fps=fps,
        substeps=n,
        dt=1.0 / (fps * n),
        voxel_size=float(vs.max()),
        transform=xf,
        frames=(samples[0].frame, samples[-1].frame),
        samples=tuple(samples),
        meters_per_unit=meters_per_unit,
        up_axis=up_axis,
        extra=extra,
    )
    cache.mkdir(parents=True, exist_ok=True)
    write_manifest(man)
    if write_usd:
        from ..adapters.usd.manifest import write_usd_manifest

        from ..export.writer import header_world_box

        from ..io.vdb import read_header

        split = name not in {h.name for h in read_header(samples[0].path)}
        write_usd_manifest(man, extent=[header_world_box(s.path, name) for s in samples], split=split)
    return man
