"""The add-on: File > Import > vdbflow result (.npz), File > Export > vdbflow key frame (.json) and
vdbflow motion cache, and Object > vdbflow: advect layer.

Owns the operators ``import_scene.vdbflow_result``, ``export_scene.vdbflow_keyframe``,
``export_scene.vdbflow_motion`` (the selected objects, the scene's frame range) and
``object.vdbflow_advect`` (the active Grease Pencil layer through a cache, the result imported), their
menu entries, and :func:`register` / :func:`unregister`.  The work is :mod:`vdbflow.blender.gpencil`'s; a
:class:`~vdbflow.VdbflowError` is reported in Blender's status bar, never as a traceback.
"""

from __future__ import annotations

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..core.errors import VdbflowError


class VDBFLOW_OT_import_result(bpy.types.Operator, ImportHelper):
    """Import a vdbflow result (.npz) as an animated Grease Pencil object"""

    bl_idname = "import_scene.vdbflow_result"
    bl_label = "Import vdbflow result"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})
    per_span: IntProperty(name="Points per span", default=8, min=1, max=256)

    def execute(self, context):
        from .gpencil import import_result

        try:
            obj = import_result(self.filepath, scene=context.scene, per_span=self.per_span)
        except VdbflowError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for o in context.view_layer.objects:
            o.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        return {"FINISHED"}


class VDBFLOW_OT_export_keyframe(bpy.types.Operator, ExportHelper):
    """Export the active Grease Pencil layer at the current frame as a vdbflow key frame (.json)"""

    bl_idname = "export_scene.vdbflow_keyframe"
    bl_label = "Export vdbflow key frame"
    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.active_object.type == "GREASEPENCIL"

    def execute(self, context):
        from .gpencil import export_keyframe

        try:
            key = export_keyframe(context.active_object, self.filepath, scene=context.scene)
        except VdbflowError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(key.strokes)} strokes of frame {key.frame:g} -> {self.filepath}")
        return {"FINISHED"}


class VDBFLOW_OT_export_motion(bpy.types.Operator):
    """Export the selected objects' motion over the scene's frame range as a vdbflow motion cache"""

    bl_idname = "export_scene.vdbflow_motion"
    bl_label = "Export vdbflow motion cache"
    directory: StringProperty(subtype="DIR_PATH")
    voxel_size: FloatProperty(name="Voxel size", default=0.05, min=1e-6)
    substeps: IntProperty(name="Substeps", default=10, min=1, max=100)

    @classmethod
    def poll(cls, context):
        return bool(context.selected_objects)

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        from .motion import export_objects

        sc = context.scene
        try:
            export_objects(
                context.selected_objects,
                self.directory,
                frames=(sc.frame_start, sc.frame_end),
                substeps=self.substeps,
                voxel_size=self.voxel_size,
                scene=sc,
            )
        except VdbflowError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"motion cache -> {self.directory}")
        return {"FINISHED"}


class VDBFLOW_OT_advect(bpy.types.Operator):
    """Carry the active Grease Pencil layer's drawing at this frame through a vdbflow motion cache"""

    bl_idname = "object.vdbflow_advect"
    bl_label = "vdbflow: advect layer"
    bl_options = {"REGISTER", "UNDO"}
    directory: StringProperty(subtype="DIR_PATH", name="Motion cache")

    @classmethod
    def poll(cls, context):
        return context.active_object is not None and context.active_object.type == "GREASEPENCIL"

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        from .gpencil import advect_layer

        try:
            advect_layer(context.active_object, self.directory, scene=context.scene)
        except VdbflowError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


def _menu_import(self, context):
    self.layout.operator(VDBFLOW_OT_import_result.bl_idname, text="vdbflow result (.npz)")


def _menu_export(self, context):
    self.layout.operator(VDBFLOW_OT_export_keyframe.bl_idname, text="vdbflow key frame (.json)")
    self.layout.operator(VDBFLOW_OT_export_motion.bl_idname, text="vdbflow motion cache")


def _menu_object(self, context):
    self.layout.operator(VDBFLOW_OT_advect.bl_idname)


CLASSES = (VDBFLOW_OT_import_result, VDBFLOW_OT_export_keyframe, VDBFLOW_OT_export_motion, VDBFLOW_OT_advect)


def register() -> None:
    """Register the operators and add their menu entries."""
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)
    bpy.types.TOPBAR_MT_file_export.append(_menu_export)
    bpy.types.VIEW3D_MT_object.append(_menu_object)


def unregister() -> None:
    """Remove the menu entries and the operators."""
    bpy.types.VIEW3D_MT_object.remove(_menu_object)
    bpy.types.TOPBAR_MT_file_export.remove(_menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
