"""The core never imports pxr, OpenImageIO or pyopenvdb: only the adapters do, and only when used."""

from __future__ import annotations

import subprocess
import sys

CORE = ["vdbflow", "vdbflow.grid", "vdbflow.transform", "vdbflow.vdb", "vdbflow.manifest", "vdbflow.sampling",
        "vdbflow.integrate", "vdbflow.window", "vdbflow.sequence", "vdbflow.inbetweening", "vdbflow.export",
        "vdbflow.export.writer", "vdbflow.scenes", "vdbflow.camera", "vdbflow.strokes", "vdbflow.keyframes",
        "vdbflow.lift", "vdbflow.render", "vdbflow.result", "vdbflow.cli"]


def test_core_modules_import_no_dcc_library():
    code = (
        "import importlib, sys\n"
        f"for m in {CORE!r}: importlib.import_module(m)\n"
        "bad = sorted(m for m in ('pxr', 'OpenImageIO', 'pyopenvdb') if m in sys.modules)\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == ""


def test_import_vdbflow_is_cheap():
    code = "import sys, vdbflow; print('numba' in sys.modules, 'scipy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
