"""Build the installable Blender add-on: ``dist/vdbflow_blender-VERSION.zip`` (``make blender-addon``).

The zip holds one add-on package, ``vdbflow_blender/``: an ``__init__.py`` with the add-on's
``bl_info`` (Blender reads it without running the file) whose ``register`` / ``unregister`` are
:mod:`vdbflow.blender`'s, and a copy of the ``vdbflow`` package under ``vdbflow_blender/lib/`` (put on
``sys.path`` when the add-on loads: the add-on runs its own copy, unless a ``vdbflow`` was imported
into Blender's Python before it).  Importing results and exporting key frames need only numpy, which Blender ships;
the demo's data and the Houdini scripts are left out.

    python tools/build_blender_addon.py [--out DIR]
"""

from __future__ import annotations

import argparse
import ast
import os
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHIM = '''"""vdbflow for Blender: results as Grease Pencil strokes, Grease Pencil layers as vdbflow key frames.

Built by tools/build_blender_addon.py; the code is vdbflow.blender (docs/blender.md).
"""

bl_info = {bl_info}

import os
import sys

_LIB = os.path.join(os.path.dirname(__file__), "lib")  # the copy of vdbflow inside this add-on
if _LIB not in sys.path:
    sys.path.insert(0, _LIB)


def register():
    from vdbflow.blender import register as _register

    _register()


def unregister():
    from vdbflow.blender import unregister as _unregister

    _unregister()
'''
SKIP_DIRS = {"__pycache__", "data", "houdini"}


def bl_info() -> dict:
    """The ``bl_info`` literal of ``vdbflow/blender/__init__.py`` (read, not imported: no bpy needed)."""
    tree = ast.parse((ROOT / "vdbflow" / "blender" / "__init__.py").read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "bl_info" for t in node.targets):
            return ast.literal_eval(node.value)
    raise SystemExit("vdbflow/blender/__init__.py has no bl_info")


def build(out: Path) -> Path:
    info = bl_info()
    version = ".".join(str(x) for x in info["version"])
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"vdbflow_blender-{version}.zip"
    tmp = path.with_suffix(".zip.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("vdbflow_blender/__init__.py", SHIM.format(bl_info=repr(info)))
        pkg = ROOT / "vdbflow"
        for folder, dirs, files in os.walk(pkg):
            rel = Path(folder).relative_to(pkg)
            dirs[:] = sorted(d for d in dirs if not (rel == Path(".") and d in SKIP_DIRS) and d != "__pycache__")
            for f in sorted(files):
                if f.endswith(".py"):
                    z.write(Path(folder) / f, f"vdbflow_blender/lib/vdbflow/{(rel / f).as_posix()}")
    os.replace(tmp, path)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "dist"), help="output folder (default dist/)")
    a = p.parse_args(argv)
    print(build(Path(a.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
