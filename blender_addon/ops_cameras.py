"""Operators that bring calibrated cameras into Blender and write them back out."""

import bpy
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ._core import expected_errors

_CALIBRATION_GLOB = "*.toml;*.json;*.yml;*.yaml;*.qca.txt;*.xml"


def _worker():
    from . import cameras_blender

    return cameras_blender


class MOCAP_OT_add_calibrated_cameras(bpy.types.Operator, ImportHelper):
    """Add one camera per calibrated camera of a Pose2Sim/Anipose Calib.toml, an EasyMocap
    intri.yml (with extri.yml beside it), a Qualisys export (.qca.txt) or a calibration .json;
    a calibrated camera of the same name already in the scene is updated instead"""

    bl_idname = "mocap.add_calibrated_cameras"
    bl_label = "Add Calibrated Cameras"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".toml"
    filter_glob: StringProperty(default=_CALIBRATION_GLOB, options={"HIDDEN"})

    def execute(self, context):
        try:
            objects, updated = _worker().load_into_scene(context.scene, self.filepath)
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        added = len(objects) - updated
        self.report({"INFO"}, f"Added {added} calibrated cameras, updated {updated} already in the scene")
        return {"FINISHED"}


class MOCAP_OT_export_calibrated_cameras(bpy.types.Operator, ExportHelper):
    """Write the scene's calibrated cameras, as they are placed now, to a calibration file
    (Calib.toml, or .json by extension); cameras made in Blender are left out"""

    bl_idname = "mocap.export_calibrated_cameras"
    bl_label = "Export Calibrated Cameras"

    filename_ext = ".toml"
    filter_glob: StringProperty(default="*.toml;*.json", options={"HIDDEN"})

    def execute(self, context):
        try:
            count = _worker().export_scene_cameras(context.scene, self.filepath)
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {count} cameras to {self.filepath}")
        return {"FINISHED"}


class MOCAP_OT_use_calibrated_camera(bpy.types.Operator):
    """Look through the active camera with its own calibrated resolution and pixel aspect
    (Blender keeps those per scene)"""

    bl_idname = "mocap.use_calibrated_camera"
    bl_label = "Use Calibrated Camera"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "CAMERA"

    def execute(self, context):
        _worker().use_camera(context.scene, context.active_object)
        return {"FINISHED"}


classes = (MOCAP_OT_add_calibrated_cameras, MOCAP_OT_export_calibrated_cameras, MOCAP_OT_use_calibrated_camera)


register, unregister = bpy.utils.register_classes_factory(classes)
