"""File-sequence patterns as DCCs write them: Houdini ``$F4`` / ``$F`` / ``$FF`` / ``$SF``, printf ``%04d``,
Nuke ``####``; matched against the files on disk, in time order.

Owns :func:`find_sequence`. One frame token per pattern, in the file name (not in folders):

==========  ===================================================  =====================================
token       matches                                              time code of the number ``n``
==========  ===================================================  =====================================
``$F4``     an integer, zero-padded to 4 (``$F`` unpadded),      ``n`` (a frame)
            negative frames as ``-001``
``%04d``    the same (printf; ``%d`` unpadded)                   ``n``
``####``    the same (Nuke/Houdini; one ``#`` a digit)           ``n``
``$FF``     a frame with a fraction, ``12``, ``12.5``, ``-3.25``  ``n`` (a fractional frame)
``$SF``     Houdini's simulation frame: one integer a timestep,  ``1 + (n - 1) / substeps``
            ``1`` at frame 1
==========  ===================================================  =====================================

Files are returned sorted by time code, so pre-roll frames (negative numbers) come first whatever
their names' lexical order.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import SequenceError, UsageError


@dataclass(frozen=True)
class SequenceFile:
    """One file of a sequence: its path, the number in its name and its time code."""

    path: Path
    number: float
    time_code: float


def _token(pattern: str):
    name = Path(pattern).name
    found = list(re.finditer(r"\$FF|\$SF|\$F\d*|%0?\d*d|#+", name))
    if len(found) != 1:
        raise UsageError(
            f"{pattern}: the file name needs exactly one frame token ($F4, $F, $FF, $SF, %04d or "
            f"####), found {len(found)}"
        )
    return name, found[0]


def find_sequence(pattern, *, substeps: int = 1) -> list[SequenceFile]:
    """The files matching ``pattern``, sorted by time code (see the module docstring for the tokens).

    Raises
    ------
    UsageError
        The pattern has no token or several.
    SequenceError
        No file matches, or two files have the same time code (``f.1.vdb`` and ``f.01.vdb``).
    """
    pattern = str(pattern)
    name, m = _token(pattern)
    tok = m.group(0)
    folder = Path(pattern).parent
    if tok == "$FF":
        num, width = r"(-?\d+(?:\.\d+)?)", 0
    else:
        num = r"(-?\d+)"
        # the padded width counts the sign, as Houdini and printf write -1 as -001 under $F4 / %04d
        width = len(tok) if tok.startswith("#") else int(re.sub(r"\D", "", tok) or 0)
    rx = re.compile("^" + re.escape(name[: m.start()]) + num + re.escape(name[m.end() :]) + "$")
    if not folder.is_dir():
        raise SequenceError(f"{pattern}: no folder {folder}")
    out = []
    for p in folder.iterdir():
        mm = rx.match(p.name)
        if not mm or not p.is_file() or len(mm.group(1)) < width:
            continue
        n = float(mm.group(1))
        tc = 1.0 + (n - 1.0) / substeps if tok == "$SF" else n
        out.append(SequenceFile(p, n, tc))
    if not out:
        raise SequenceError(f"{pattern}: no file matches (token {tok!r} in {folder})")
    out.sort(key=lambda f: f.time_code)
    for a, b in zip(out, out[1:]):
        if math.isclose(a.time_code, b.time_code, abs_tol=1e-9):
            raise SequenceError(f"{pattern}: {a.path.name} and {b.path.name} are the same frame")
    return out
