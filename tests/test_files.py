"""core.files: which entries of a bounded store go first (the window store's and the camera memo's)."""

from __future__ import annotations

from pathlib import Path

from vdbflow.core.files import least_recently_used


def test_the_least_recently_used_go_first_until_the_bounds_hold():
    entries = [(3.0, 10, Path("c")), (1.0, 30, Path("a")), (2.0, 20, Path("b")), (1.0, 5, Path("a2"))]
    assert least_recently_used(entries) == []  # no bound
    assert least_recently_used(entries, max_count=2) == [Path("a"), Path("a2")]  # ties by path
    assert least_recently_used(entries, max_count=4) == []
    assert least_recently_used(entries, max_bytes=30) == [Path("a"), Path("a2")]  # 65 bytes -> 30
    assert least_recently_used(entries, max_bytes=45, keep=Path("a")) == [Path("a2"), Path("b")]  # -> 40
    assert least_recently_used(entries, max_count=3, max_bytes=1000) == [Path("a")]
    assert least_recently_used(entries, max_count=0, keep=Path("c")) == [Path("a"), Path("a2"), Path("b")]
