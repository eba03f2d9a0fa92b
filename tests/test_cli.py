"""The CLI's contract, in-process and through the installed script."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

import vdbflow
from vdbflow import cli


def test_version_in_process(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["--version"])
    assert info.value.code == 0
    assert vdbflow.__version__ in capsys.readouterr().out


def _script():
    exe = shutil.which("vdbflow", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert exe, "the vdbflow console script is not installed next to this Python"
    return exe


def test_installed_script_help_lists_subcommands():
    out = subprocess.run([_script(), "--help"], capture_output=True, text=True, check=True).stdout
    for name, _ in cli._available():
        assert name in out


def test_installed_script_version():
    out = subprocess.run([_script(), "--version"], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"vdbflow {vdbflow.__version__}"


def test_version_builds_no_command():
    code = "import sys; from vdbflow import cli\ntry:\n    cli.main(['--version'])\nexcept SystemExit as e:\n"
    code += "    print(e.code, sorted(m for m in sys.modules if m.startswith('vdbflow.cli.commands.')))"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1] == "0 []", out.stdout + out.stderr


def test_vdbflow_error_is_a_one_line_error_and_exit_1(monkeypatch, capsys):
    def boom(args):
        raise vdbflow.VdbflowError("the file is on fire")

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda only=None: parser)
    sub = next(a for a in parser._actions if a.dest == "command")
    p = sub.add_parser("boom")
    p.set_defaults(_run=boom)
    assert cli.main(["boom"]) == 1
    err = capsys.readouterr().err
    assert err == "error: the file is on fire\n"


def test_unexpected_exception_keeps_traceback(monkeypatch):
    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda only=None: parser)
    sub = next(a for a in parser._actions if a.dest == "command")
    p = sub.add_parser("bug")
    p.set_defaults(_run=lambda a: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        cli.main(["bug"])


def test_a_command_builds_only_its_own_parser():
    # start-up of `vdbflow advect`: the demo command's defaults (vdbflow.app.demo) are not imported
    code = (
        "import sys; from vdbflow.cli import build_parser; "
        "a = build_parser('advect').parse_args(['advect', 'C', '--keyframe', 'K', '--out', 'O']); "
        "print(a.cache, a.window_cache, 'vdbflow.app.demo' in sys.modules)"
    )
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.split() == ["C", "True", "False"], out.stderr
    full = cli.build_parser()
    assert {"advect", "demo", "export"} <= set(next(a for a in full._actions if a.dest == "command").choices)


#: what `vdbflow advect` never needs at start-up, and a second run (the camera kept) never needs at all
_HEAVY = ("scipy", "pxr", "dask", "distributed", "OpenImageIO", "matplotlib", "numba", "skia", "imageio", "blosc")

_IMPORTED = """
import runpy, sys
before = set(sys.modules)
sys.argv = ["vdbflow", *sys.argv[1:]]
try:
    runpy.run_module("vdbflow.cli", run_name="__main__")
except SystemExit as exc:
    assert not exc.code, exc.code
print(" ".join(sorted({m for m in sys.modules if m.split(".")[0] in %r or m.startswith("scipy.")})))
"""


def _imported(*args, cwd) -> set:
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    code = _IMPORTED % (_HEAVY,)
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.strip().splitlines()[-1].split())


def test_advect_start_up_and_a_second_run_import_only_what_they_use(tmp_path):
    """Start-up of `vdbflow advect` (the parser) imports none of the heavy libraries, nor numpy; a second run with a
    stage's camera (kept in the cache, see read_usd_camera) and the stored window imports neither pxr nor
    scipy.linalg (its cached kernels load without numba's registries, core.jit) nor any other of scipy's
    subpackages, dask or matplotlib."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    code = (  # nor numpy: the defaults it shows are draw.defaults'
        "import sys; from vdbflow.cli import build_parser; build_parser('advect'); "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {(*_HEAVY, 'numpy')!r}))"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr

    from test_cmd_advect_render import KEY_JSON, _moving_camera_stage, uniform_cache

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    (tmp_path / "key.json").write_text(KEY_JSON)
    _moving_camera_stage(tmp_path / "shot.usda")
    run = ["advect", "cache", "--keyframe", "key.json", "--stage", "shot.usda", "--camera", "/cam"]
    run += ["--window", "on", "--progress", "none", "--out", "r.npz"]
    first = _imported(*run, cwd=tmp_path)
    assert {"pxr", "numba"} <= {m.split(".")[0] for m in first}  # the first run reads the stage
    second = _imported(*run, cwd=tmp_path)
    assert "numba" in second
    # nor blosc: the key's grid comes from the history index, its file is not decoded (app.advect._key_voxels)
    unused = ("pxr", "dask", "distributed", "matplotlib", "OpenImageIO", "skia", "imageio", "blosc")
    unused += ("scipy.linalg", "scipy.interpolate", "scipy.spatial", "scipy.optimize", "scipy.sparse", "scipy.special")
    assert not {m for m in second if m.split(".")[0] in unused or ".".join(m.split(".")[:2]) in unused}


def test_the_camera_is_kept_unless_no_camera_cache(tmp_path, monkeypatch):
    """The stage's camera goes to CACHE/.vdbflow-cameras/ by default and with --no-window-cache (which is
    about the window's fields and the history index); --no-camera-cache neither reads nor writes it."""
    from test_cmd_advect_render import KEY_JSON, _moving_camera_stage, uniform_cache

    import vdbflow.adapters.usd.camera as usd_camera
    from vdbflow.cli.commands.advect import CAMERA_MEMO

    uniform_cache(tmp_path / "cache", step=(1, 0, 0))
    (tmp_path / "key.json").write_text(KEY_JSON)
    _moving_camera_stage(tmp_path / "shot.usda")
    monkeypatch.chdir(tmp_path)
    reads = []  # the camera read from the stage through pxr (not from the memo)
    through_pxr = usd_camera._read_usd_camera
    monkeypatch.setattr(usd_camera, "_read_usd_camera", lambda *a: reads.append(1) or through_pxr(*a))
    run = ["advect", "cache", "--keyframe", "key.json", "--stage", "shot.usda", "--camera", "/cam"]
    run += ["--window", "on", "--progress", "none", "--out", "r.npz"]
    memo = tmp_path / "cache" / CAMERA_MEMO

    def kept():
        return {f.name: (f.read_bytes(), f.stat().st_mtime_ns) for f in memo.glob("*")}

    assert cli.main([*run, "--no-camera-cache"]) == 0  # with no memo: none written
    assert not memo.exists() and len(reads) == 1 and (tmp_path / "cache" / ".vdbflow-history").is_dir()

    def cameras():
        return [f for f in memo.glob("*.npz") if not f.name.startswith("frame-")]

    assert cli.main(run) == 0  # the default: read through pxr once and kept, with the frame's states
    assert len(cameras()) == 1 and len(reads) == 2 and len(list(memo.glob("frame-*.npz"))) == 1
    with np.load(r := tmp_path / "r.npz") as z:
        first = {k: z[k] for k in z.files}
    assert str(first["stage"]) == str(tmp_path / "shot.usda")  # absolute: what render --occlude hides behind
    assert cli.main(run) == 0  # the default again: taken from the memo, the states too
    assert len(reads) == 2
    with np.load(r) as z:  # bit for bit the run that computed them
        assert all(np.array_equal(z[k], v, equal_nan=v.dtype.kind == "f") for k, v in first.items())
    assert cli.main([*run, "--no-window-cache"]) == 0  # the memo still used
    assert len(reads) == 2 and len(cameras()) == 1
    before = kept()
    assert cli.main([*run, "--no-camera-cache"]) == 0  # with a memo: not read (pxr again), not written
    assert len(reads) == 3 and kept() == before
