"""The wheel carries everything the demo needs: built, installed into a fresh venv, run in an empty folder."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_demo_runs_from_an_installed_wheel(tmp_path):
    # build from a copy: setuptools leaves build/ beside the sources it builds
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        symlinks=True,
        ignore=shutil.ignore_patterns(
            ".git", ".venv*", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", "demo_out", "tests"
        ),
    )
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q", "-w", str(dist)],
        check=True,
        capture_output=True,
        text=True,
    )
    (wheel,) = dist.glob("vdbflow-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for data in sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "data").rglob("*") if p.is_file()):
        assert f"vdbflow/{data}" in names, f"{data} is not in the wheel"
    for script in ("hython_export.py", "python_sop_snippet.py", "vdbflow_houdini.py", "README.md"):
        assert f"vdbflow/houdini/{script}" in names, f"houdini_export/{script} is not in the wheel"
    for module in ("__init__.py", "addon.py", "gpencil.py", "motion.py", "units.py"):  # the Blender add-on's package
        assert f"vdbflow/blender/{module}" in names, f"vdbflow/blender/{module} is not in the wheel"

    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)  # no system site packages
    py = venv / "bin" / "python"
    # nothing of this checkout on the path: pip would take a vdbflow*.egg-info on PYTHONPATH as installed
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}:/usr/bin:/bin"
    # numpy 1.x as in the project's own venv (tools/bootstrap.sh); --no-compile: pip would byte-compile
    # every module of every dependency (~20 s CPU), where the demo below imports a few of them
    r = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--no-compile", str(wheel), "numpy<2"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (venv / "bin" / "vdbflow").is_file(), "pip installed no vdbflow script"

    work = tmp_path / "empty"
    work.mkdir()
    r = subprocess.run(
        [str(venv / "bin" / "vdbflow"), "demo", "--quick", "--out", "out", "--quiet"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    out = work / "out"
    for name in ("report.html", "summary.json", "result.npz", "cache/motion.json", "frames/strokes.0001.png"):
        assert (out / name).is_file(), name
    # the installed package, not this checkout, ran the demo
    r = subprocess.run(
        [str(py), "-c", "import vdbflow; print(vdbflow.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert str(venv) in r.stdout and str(ROOT) not in r.stdout
    # the Houdini scripts come with it: their module imports (no `hou` needed until a SOP is cooked)
    r = subprocess.run(
        [str(py), "-c", "import vdbflow.houdini.vdbflow_houdini as h; print(h.__file__, callable(h.export_sampled))"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(str(venv)) and r.stdout.split()[-1] == "True"
