"""The layer contract holds (and bites); the core never imports pxr, OpenImageIO or pyopenvdb, nothing but
vdbflow.blender imports bpy; import vdbflow is cheap."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).parent / "lint-imports"

CORE = [
    "vdbflow",
    "vdbflow.core.grid",
    "vdbflow.core.transform",
    "vdbflow.io.vdb",
    "vdbflow.io.manifest",
    "vdbflow.field.sampling",
    "vdbflow.field.integrate",
    "vdbflow.field.window",
    "vdbflow.field.sequence",
    "vdbflow.field.inbetweening",
    "vdbflow.export",
    "vdbflow.export.writer",
    "vdbflow.app.scenes",
    "vdbflow.core.camera",
    "vdbflow.core.strokes",
    "vdbflow.io.keyframes",
    "vdbflow.draw.lift",
    "vdbflow.draw.render",
    "vdbflow.core.curves",
    "vdbflow.io.result",
    "vdbflow.app.advect",
    "vdbflow.cli",
]


def _lint(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(root / ".importlinter"), "--no-cache"],
        capture_output=True,
        text=True,
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
    )


def test_the_layer_contract_is_kept():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Contracts: 3 kept, 0 broken." in r.stdout


def _lint_with(tmp_path, module: str, code: str) -> subprocess.CompletedProcess:
    """The contracts run on a copy of the package whose ``module`` (a path under vdbflow/) ends with ``code``."""
    shutil.copytree(ROOT / "vdbflow", tmp_path / "vdbflow", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / ".importlinter", tmp_path / ".importlinter")
    f = tmp_path / "vdbflow" / module
    f.write_text(f.read_text() + code)
    return _lint(tmp_path)


def test_bpy_outside_vdbflow_blender_breaks_the_contract(tmp_path):
    r = _lint_with(tmp_path, "app/render.py", "\n\ndef _bl():\n    import bpy  # noqa\n")
    assert r.returncode != 0
    assert "Only vdbflow.blender imports bpy (Blender's modules) BROKEN" in r.stdout
    assert "vdbflow.app.render -> bpy" in r.stdout


def test_a_wrong_way_import_breaks_the_contract(tmp_path):
    r = _lint_with(tmp_path, "core/grid.py", "\n\ndef _up():\n    from ..draw.render import display_list  # noqa\n")
    assert r.returncode != 0
    assert "vdbflow.core.grid -> vdbflow.draw.render" in r.stdout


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


def test_the_flat_module_paths_of_0_1_are_gone_and_the_public_names_stay():
    import vdbflow
    from vdbflow.app.render import render_frames
    from vdbflow.draw.render import render_frame

    for old in ("vdbflow.render", "vdbflow.vdb", "vdbflow.export.stage_usd", "vdbflow.result"):
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(old)
    assert vdbflow.render_frames is render_frames and vdbflow.render_frame is render_frame


def test_vdbflow_export_names_only_its_own_modules():
    """The USD export names are vdbflow.X (the adapter's); vdbflow.export says so instead of serving them."""
    import vdbflow
    import vdbflow.export as ex
    from vdbflow.adapters.usd import export as usd_export, stage
    from vdbflow.export.motion import array_motion

    for name in ex.MOVED:
        with pytest.raises(ImportError, match=rf"vdbflow\.export\.{name} is now vdbflow\.{name}"):
            exec(f"from vdbflow.export import {name}", {})
        assert name not in dir(ex)
    assert vdbflow.export_motion is usd_export.export_motion
    assert (vdbflow.stage_motion, vdbflow.camera_path, vdbflow.export_stage) == (
        stage.stage_motion,
        stage.camera_path,
        stage.export_stage,
    )
    assert vdbflow.array_motion is ex.array_motion is array_motion
    for name in ex.__all__:  # every name it serves is one of its own modules'
        assert getattr(ex, name).__module__.startswith("vdbflow.export."), name


def test_no_module_imports_itself_through_others():
    """No import cycle between vdbflow's modules, deferred imports included (grimp sees them all)."""
    import grimp

    g = grimp.build_graph("vdbflow", cache_dir=None)
    cycles = [
        (a, b)
        for a in sorted(g.modules)
        for b in sorted(g.find_modules_directly_imported_by(a))
        if g.find_shortest_chain(importer=b, imported=a)
    ]
    assert len(g.modules) > 50 and cycles == []


def test_use_cases_pass_option_groups_and_import_no_private_names():
    """vdbflow.app's callers of the advection engine hand it the option groups (Integration, Window,
    Lift, Refit), not their fields one by one, and import no other module's private names."""
    import ast

    singles = {"order", "steps_per_substep", "time_interpolation", "method", "frame", "outside"}
    bad = []
    for f in sorted((ROOT / "vdbflow" / "app").glob("*.py")):
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.ImportFrom):
                bad += [
                    f"{f.name}: imports {a.name}" for a in n.names if a.name.startswith("_") and a.name != "__all__"
                ]
            if isinstance(n, ast.Call):
                name = getattr(n.func, "id", getattr(n.func, "attr", None))
                if name in ("advect_sequence", "inbetween"):
                    given = singles & {k.arg for k in n.keywords}
                    bad += [f"{f.name}:{n.lineno}: {name}({', '.join(sorted(given))}=...)"] if given else []
    assert not bad, bad
