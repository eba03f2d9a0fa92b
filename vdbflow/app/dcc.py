"""A motion cache a DCC can play: one whole-frame file per frame and a USD layer at integer time codes.

Owns :func:`write_dcc_sequence`.  vdbflow's own cache names a file per substep
(``vel/vel.0001.00.vdb``, time code ``1.0``) and ``motion.usda`` time-samples them at fractional time
codes; a DCC reading ``filePath`` as a file sequence (Blender) takes the last digit group as the frame
and so finds no file at most frames.  This writes, inside the cache folder,

* ``dcc/vel.FFFF.vdb`` -- one file per whole frame ``F`` (four digits, ``%04d``; Houdini ``$F4``,
  Blender's volume sequence), the frame's first substep (substep 0, at time code ``F``): a **hard link**
  to it (no copy, no extra space), or a copy where the file system refuses hard links (another
  device, no link support) or when asked (``copy=True``);
* ``motion_dcc.usda`` -- a ``UsdVol.Volume`` like ``motion.usda`` (the same stage metrics, extents
  per file, fields) whose ``filePath`` is time-sampled at the integer time codes ``F`` with
  ``./dcc/vel.FFFF.vdb``; its ``vdbflow:schema`` is ``vdbflow.motion.dcc``.

``motion.json`` and ``motion.usda`` are left as they are; vdbflow itself never reads the DCC files.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import shutil
from pathlib import Path

from ..core.errors import SequenceError
from ..io.manifest import Manifest, Sample, read_manifest

__all__ = ["write_dcc_sequence", "DCC_DIR", "DCC_USD"]

#: the folder of the whole-frame files, inside the cache
DCC_DIR = "dcc"
#: the DCC manifest layer's name
DCC_USD = "motion_dcc.usda"
_NO_LINK = {errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EACCES}


def _place(src: Path, dst: Path, copy: bool) -> str:
    """``dst`` made the same file as ``src`` (replacing an older one); returns "link" or "copy"."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        if not copy:
            try:
                os.link(src, tmp)
                os.replace(tmp, dst)
                return "link"
            except OSError as exc:
                if exc.errno not in _NO_LINK:
                    raise
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
        return "copy"
    finally:
        if tmp.exists():
            tmp.unlink()


def write_dcc_sequence(cache, *, copy: bool = False, write_usd: bool = True) -> tuple[Manifest, dict]:
    """Write ``CACHE/dcc/`` and ``CACHE/motion_dcc.usda`` (see the module docstring) for a motion cache.

    Parameters
    ----------
    cache : path
        The cache folder (its ``motion.json``).
    copy : bool, keyword-only
        Copy the files instead of hard-linking them.
    write_usd : bool, keyword-only
        Also write ``motion_dcc.usda`` (needs usd-core).

    Returns
    -------
    (Manifest, dict)
        The DCC manifest (one sample per frame, at integer time codes; never written as JSON) and the
        count of files ``{"link": n, "copy": m}``.

    Raises
    ------
    SequenceError
        The cache is unreadable, or a frame has no file at its whole-frame time code.
    """
    man = read_manifest(cache)
    out = man.cache_dir / DCC_DIR
    whole = [s for s in man.samples if s.substep == 0]
    frames = sorted({s.frame for s in man.samples})
    missing = sorted(set(frames) - {s.frame for s in whole})
    if missing:
        raise SequenceError(f"{man.cache_dir}: frames {missing[:5]} have no substep-0 file to show at the whole frame")
    try:
        out.mkdir(exist_ok=True)
    except OSError as exc:
        raise SequenceError(f"{out}: cannot create the DCC folder ({exc.strerror or exc})") from None
    counts = {"link": 0, "copy": 0}
    samples = []
    for s in whole:
        rel = f"{DCC_DIR}/{man.grid}.{s.frame:04d}.vdb"
        dst = man.cache_dir / rel
        try:
            counts[_place(s.path, dst, copy)] += 1
        except OSError as exc:
            raise SequenceError(f"{dst}: cannot write the frame's file ({exc.strerror or exc})") from None
        samples.append(Sample(time=s.time, time_code=float(s.frame), frame=s.frame, substep=0, file=rel, path=dst))
    dcc = dataclasses.replace(man, substeps=1, dt=1.0 / man.fps, samples=tuple(samples))
    if write_usd:
        from ..adapters.usd.manifest import write_usd_manifest
        from ..export.writer import header_world_box
        from ..io.vdb import read_header

        split = man.grid not in {h.name for h in read_header(samples[0].path)}
        write_usd_manifest(
            dcc,
            extent=[header_world_box(s.path, man.grid) for s in samples],
            split=split,
            name=DCC_USD,
            schema="vdbflow.motion.dcc",
        )
    return dcc, counts
