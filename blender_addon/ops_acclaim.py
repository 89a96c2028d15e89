"""File > Import / Export "Acclaim" operators; the work is in ``acclaim_blender``."""

import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ._core import expected_errors


class IMPORT_ANIM_OT_acclaim(bpy.types.Operator, ImportHelper):
    """Import an Acclaim motion (.amc with its .asf skeleton) or a skeleton alone (.asf)"""

    bl_idname = "import_anim.acclaim"
    bl_label = "Import Acclaim"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".amc"
    filter_glob: StringProperty(default="*.amc;*.asf", options={"HIDDEN"})
    asf_filepath: StringProperty(
        name="Skeleton (.asf)",
        subtype="FILE_PATH",
        default="",
        description="ASF skeleton of the motion; empty: found beside the .amc "
        "(take.amc → take.asf, CMU 02_01.amc → 02.asf)",
    )
    global_scale: FloatProperty(
        name="Scale",
        default=1.0,
        min=1e-6,
        soft_min=0.001,
        soft_max=1000.0,
        description="Multiplier on top of the ASF length units, which already give metres",
    )
    fps: FloatProperty(
        name="Frame Rate",
        default=120.0,
        min=0.01,
        soft_max=1000.0,
        description="Frame rate of the motion; sets the scene rate (CMU: 120)",
    )
    frame_start: IntProperty(name="Start Frame", default=1, description="Scene frame of the first AMC frame")
    use_limits: BoolProperty(
        name="Joint Limits",
        default=False,
        description="Add Limit Rotation constraints from the ASF dof and limits (exact for "
        "bones that point along a joint axis, approximate otherwise)",
    )

    def execute(self, context):
        try:
            worker = _worker()
            obj = worker.import_acclaim(
                self.filepath,
                asf_filepath=self.asf_filepath or None,
                global_scale=self.global_scale,
                fps=self.fps,
                frame_start=self.frame_start,
                use_limits=self.use_limits,
                context=context,
            )
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Imported {obj.name} ({len(obj.data.bones)} bones)")
        return {"FINISHED"}


class EXPORT_ANIM_OT_acclaim(bpy.types.Operator, ExportHelper):
    """Export the active armature's action as an Acclaim motion (.amc), with its .asf beside it"""

    bl_idname = "export_anim.acclaim"
    bl_label = "Export Acclaim"

    filename_ext = ".amc"
    filter_glob: StringProperty(default="*.amc", options={"HIDDEN"})
    use_degrees: BoolProperty(
        name="Degrees", default=True, description="Write angles in degrees (:DEGREES), else radians"
    )

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def execute(self, context):
        try:
            amc, asf = _worker().export_acclaim(context.active_object, self.filepath, degrees=self.use_degrees)
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {amc.name} and {asf.name}")
        return {"FINISHED"}


def _worker():
    from . import acclaim_blender

    return acclaim_blender


def menu_import(self, context):
    self.layout.operator(IMPORT_ANIM_OT_acclaim.bl_idname, text="Acclaim (.asf/.amc)")


def menu_export(self, context):
    self.layout.operator(EXPORT_ANIM_OT_acclaim.bl_idname, text="Acclaim (.amc)")


classes = (IMPORT_ANIM_OT_acclaim, EXPORT_ANIM_OT_acclaim)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)
    bpy.types.TOPBAR_MT_file_export.append(menu_export)


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister_classes()
