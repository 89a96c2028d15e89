"""Export the active armature's take from the Mocap panel: BVH and FBX (``take_export``).

The file browser warns when the chosen file exists; choosing it there is the user's
confirmation, so only a name chosen in the browser may replace a file. A script that calls
the operator with a file that exists is refused unless it passes ``replace_existing``.
"""

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty
from bpy_extras.io_utils import ExportHelper

from ._core import expected_errors

_REPLACE = BoolProperty(
    name="Replace Existing",
    default=False,
    options={"HIDDEN", "SKIP_SAVE"},
    description="Replace the file if it exists (set when the file browser, which warns about it, chose the name)",
)


class _TakeExport(ExportHelper):
    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE"

    def invoke(self, context, event):
        self.replace_existing = True
        return ExportHelper.invoke(self, context, event)


class EXPORT_ANIM_OT_mocap_bvh(bpy.types.Operator, _TakeExport):
    """Export the active armature's take as BVH (ASF joints and rest pose, Y up), as capture writes it"""

    bl_idname = "export_anim.mocap_bvh"
    bl_label = "Export Take BVH"

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})
    replace_existing: _REPLACE
    scale: EnumProperty(
        name="Units",
        default="metres",
        items=[
            ("metres", "Metres", "Offsets and root positions in metres"),
            ("inches", "Inches", "Offsets and root positions in inches"),
            ("asf", "ASF Units", "The skeleton's own length unit"),
        ],
    )

    def execute(self, context):
        from . import take_export

        try:
            path = take_export.export_bvh(
                context.active_object, self.filepath, self.scale, self.replace_existing, context.scene
            )
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {path}")
        return {"FINISHED"}


class EXPORT_SCENE_OT_mocap_fbx(bpy.types.Operator, _TakeExport):
    """Export the active armature and its take as FBX, by Blender's FBX exporter"""

    bl_idname = "export_scene.mocap_fbx"
    bl_label = "Export Take FBX"

    filename_ext = ".fbx"
    filter_glob: StringProperty(default="*.fbx", options={"HIDDEN"})
    replace_existing: _REPLACE
    include_meshes: BoolProperty(
        name="Skinned Meshes", default=True, description="Export the meshes the armature deforms with it"
    )

    def execute(self, context):
        from . import take_export

        try:
            path = take_export.export_fbx(
                context.active_object, self.filepath, self.include_meshes, self.replace_existing, context
            )
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Wrote {path}")
        return {"FINISHED"}


classes = (EXPORT_ANIM_OT_mocap_bvh, EXPORT_SCENE_OT_mocap_fbx)

register, unregister = bpy.utils.register_classes_factory(classes)
