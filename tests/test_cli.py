"""The CLI's contract, in-process and through the installed script."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
import subprocess
import sys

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
