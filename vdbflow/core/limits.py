"""Limits: the memory cap for every allocation whose size comes from input data,
and the most work one export may plan.

The cap defaults to 8 GiB and can be set with the environment variable
``VDBFLOW_MEMORY_CAP`` (bytes, or with a K/M/G suffix) or :func:`set_memory_cap`.
An export plans at most :data:`MAX_EXPORT_FILES` files and
:data:`MAX_EXPORT_BYTES` bytes unless told otherwise (``--max-files``,
``--max-bytes``); see docs/reliability.md.
"""

from __future__ import annotations

import os

from .errors import MemoryCapError, VdbflowError

_UNITS = {"": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def _parse(text: str, label: str = "VDBFLOW_MEMORY_CAP") -> int:
    t = text.strip().upper().removesuffix("B").removesuffix("I")
    unit = t[-1] if t and t[-1] in _UNITS else ""
    number = t[: len(t) - len(unit)]
    try:
        value = int(float(number) * _UNITS[unit])
    except ValueError:
        raise VdbflowError(f"{label}={text!r} is not a size (e.g. 8G, 512M)") from None
    if value <= 0:
        raise VdbflowError(f"{label}={text!r} must be positive")
    return value


_cap: int | None = None


def memory_cap() -> int:
    """The current cap in bytes."""
    if _cap is not None:
        return _cap
    env = os.environ.get("VDBFLOW_MEMORY_CAP")
    return _parse(env) if env else 8 << 30


def set_memory_cap(nbytes: int | None) -> None:
    """Set the cap in bytes (``None`` restores the default / environment value)."""
    global _cap
    _cap = None if nbytes is None else int(nbytes)


def check_allocation(nbytes: int, what: str) -> None:
    """Raise :class:`MemoryCapError` if ``nbytes`` exceeds the cap; ``what`` names the data."""
    cap = memory_cap()
    if nbytes > cap:
        raise MemoryCapError(
            f"{what} would need {nbytes / 2**30:.2f} GiB, over the memory cap of "
            f"{cap / 2**30:.2f} GiB (set VDBFLOW_MEMORY_CAP to raise it)"
        )


#: the most substep files one export may plan (``vdbflow export --max-files`` raises it)
MAX_EXPORT_FILES = 100_000
#: the most bytes one export may plan, estimated uncompressed (``--max-bytes`` raises it)
MAX_EXPORT_BYTES = 64 << 30


def parse_size(text: str, label: str = "size") -> int:
    """A size such as ``512M``, ``8G`` or ``1000000`` in bytes (K/M/G/T are powers of 1024);
    ``label`` names the setting in the error."""
    return _parse(text, label)
