"""Building the C++ peers the benchmarks measure against (OpenVDB's own tools, Debian's libopenvdb-dev)."""

from __future__ import annotations

import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
BUILD = HERE / "build"


def build_peer(name: str) -> pathlib.Path:
    """Compile ``peers/NAME.cpp`` into ``build/NAME`` unless the binary is newer; returns its path."""
    src = HERE / "peers" / f"{name}.cpp"
    exe = BUILD / name
    BUILD.mkdir(exist_ok=True)
    if not exe.exists() or exe.stat().st_mtime < src.stat().st_mtime:
        cmd = ["g++", "-O3", "-std=c++17", str(src), "-lopenvdb", "-ltbb", "-lImath-3_1", "-o", str(exe)]
        print("compiling peer:", " ".join(cmd), file=sys.stderr, flush=True)
        subprocess.run(cmd, check=True)
    return exe
