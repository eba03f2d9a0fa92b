"""vdbflow in Blender (4.5 LTS): the only code of vdbflow that imports ``bpy``.

A package at the top of the layers, beside :mod:`vdbflow.cli` (``.importlinter``).  It is both a
library for Blender's Python (``bpy`` as a module, or Blender's own console) and an add-on:

* :func:`vdbflow.blender.gpencil.import_result` -- a vdbflow result (``.npz``) as an animated Grease
  Pencil v3 object, placed in 3D where the strokes are;
* :func:`vdbflow.blender.gpencil.export_keyframe` -- a Grease Pencil layer's strokes at a frame as a
  vdbflow key frame (JSON, a depth per point);
* :func:`vdbflow.blender.motion.export_objects` -- animated objects to a motion cache, and
  :func:`vdbflow.blender.gpencil.advect_layer` -- a layer's drawing through a cache and back;
* :mod:`vdbflow.blender.addon` -- the operators (File > Import / Export) and ``register`` /
  ``unregister``; ``make blender-addon`` builds the installable ``.zip`` (``docs/blender.md``).

Nothing here is imported by ``import vdbflow``.
"""

from __future__ import annotations

bl_info = {
    "name": "vdbflow",
    "author": "vdbflow",
    "version": (0, 1, 0),
    "blender": (4, 5, 0),
    "location": "File > Import / Export",
    "description": "vdbflow results as Grease Pencil strokes, Grease Pencil layers as vdbflow key frames",
    "category": "Import-Export",
}


def register() -> None:
    """Register the add-on's operators and menu entries."""
    from . import addon

    addon.register()


def unregister() -> None:
    """Remove what :func:`register` added."""
    from . import addon

    addon.unregister()
