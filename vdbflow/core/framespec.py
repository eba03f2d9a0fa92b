"""Frame specs as render farms write them: ``1-10``, ``1-3,5,7-20x2``, ``-11-144``, and ``A:B``.

Owns :class:`FrameSpec` and :func:`parse_frames`.  Farm specs are parsed by
``fileseq``'s ``FrameSet`` (whole frames, any order, steps ``xN``, ``yN``,
``:N``); ``A:B`` (inclusive, fractional allowed) stays vdbflow's own span.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .errors import VdbflowError

_SPAN = re.compile(r"^\s*(-?\d+(?:\.\d*)?|-?\.\d+)\s*:\s*(-?\d+(?:\.\d*)?|-?\.\d+)\s*$")
#: a frame set larger than this is not a shot (guards the expansion of ``1-1000000000``)
MAX_FRAMES = 1_000_000


@dataclass(frozen=True)
class FrameSpec:
    """The frames of a ``--frames`` value.

    Attributes
    ----------
    text : str
        As given.
    frames : tuple of int or None
        The whole frames of a farm spec, sorted, no repeats (None for a span).
    span : tuple of (float, float) or None
        ``(A, B)`` of an ``A:B`` span (None for a farm spec).
    """

    text: str
    frames: tuple[int, ...] | None = None
    span: tuple[float, float] | None = None

    @property
    def first(self) -> float:
        return self.span[0] if self.span is not None else self.frames[0]

    @property
    def last(self) -> float:
        return self.span[1] if self.span is not None else self.frames[-1]

    def bounds(self) -> tuple[float, float]:
        """(first, last) of the spec."""
        return (self.first, self.last)

    def runs(self) -> list[tuple[int, int]]:
        """The whole frames as inclusive runs ``[(a, b), ...]`` of consecutive frames.

        Raises VdbflowError for a span with fractional ends."""
        if self.span is not None:
            a, b = self.span
            if not (float(a).is_integer() and float(b).is_integer()):
                raise VdbflowError(f"--frames {self.text}: whole frames are needed here")
            return [(int(a), int(b))] if b >= a else []
        return runs_of(self.frames)

    def contiguous(self) -> bool:
        return self.span is not None or len(self.runs()) <= 1

    def contains(self, frame: float, eps: float = 1e-9) -> bool:
        """Is ``frame`` in the spec?  A fractional frame of a farm spec belongs to its whole frame
        (``floor``), so chunks ``1-10`` and ``11-20`` split the substeps of a clip between them."""
        if self.span is not None:
            return self.span[0] - eps <= frame <= self.span[1] + eps
        f = math.floor(frame + eps)
        lo, hi = 0, len(self.frames)
        while lo < hi:
            mid = (lo + hi) // 2
            if self.frames[mid] < f:
                lo = mid + 1
            else:
                hi = mid
        return lo < len(self.frames) and self.frames[lo] == f


def runs_of(frames) -> list[tuple[int, int]]:
    """Whole frames (any order, repeats allowed) as sorted inclusive runs ``[(a, b), ...]`` of consecutive frames."""
    out: list[tuple[int, int]] = []
    for f in sorted(set(int(x) for x in frames)):
        if out and f == out[-1][1] + 1:
            out[-1] = (out[-1][0], f)
        else:
            out.append((f, f))
    return out


def parse_frames(text: str) -> FrameSpec:
    """``A:B`` or a farm frame spec -> :class:`FrameSpec`.

    Raises
    ------
    VdbflowError
        The text is neither, or names no frames, or too many.
    """
    s = str(text).strip()
    m = _SPAN.match(s)
    if m:
        a, b = float(m.group(1)), float(m.group(2))
        if not (math.isfinite(a) and math.isfinite(b)) or b < a:
            raise VdbflowError(f"frames {text!r}: FIRST:LAST needs LAST >= FIRST")
        return FrameSpec(text=s, span=(a, b))
    from fileseq import FrameSet
    from fileseq.exceptions import FileSeqException

    try:
        fs = FrameSet(s.replace(" ", ""))
    except (FileSeqException, ValueError) as exc:
        raise VdbflowError(
            f"frames {text!r}: not a frame spec ({str(exc).splitlines()[0]}); "
            "write e.g. 1-144, 1-3,5,7-20x2, -11-144 or 1:144"
        ) from None
    if len(fs) > MAX_FRAMES:
        raise VdbflowError(f"frames {text!r}: {len(fs):,} frames, over the limit of {MAX_FRAMES:,}")
    vals = []
    for f in fs:
        if int(f) != f:
            raise VdbflowError(f"frames {text!r}: a frame spec names whole frames (use A:B for a fractional span)")
        vals.append(int(f))
    if not vals:
        raise VdbflowError(f"frames {text!r}: no frames")
    return FrameSpec(text=s, frames=tuple(sorted(set(vals))))
