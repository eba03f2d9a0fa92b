"""One module per ``vdbflow`` subcommand (see :mod:`vdbflow.cli`), and their shared argument types."""

from __future__ import annotations

import argparse


def frame_range(text: str) -> tuple[int, int]:
    """``A:B`` -> whole frames ``(A, B)`` (an argparse type)."""
    try:
        a, b = text.split(":")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST:LAST frames, e.g. 1:144, got {text!r}") from None


def frame_span(text: str) -> tuple[float, float]:
    """``A:B`` -> frames ``(A, B)``, fractional allowed (an argparse type)."""
    try:
        a, b = text.split(":")
        return float(a), float(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected FIRST:LAST frames, e.g. 1:48, got {text!r}") from None
