"""Show Footage: a take's footage and masks behind each calibrated camera (``footage_blender``)."""

import bpy
from bpy.props import BoolProperty, FloatProperty, StringProperty

from ._core import expected_errors


def show_footage(operator, context, take_dir, masks=True, footage_alpha=0.8, mask_alpha=0.35, failure="ERROR"):
    """Run the worker for ``operator`` and report the outcome (a failure at level
    ``failure``: Capture's take stands without its footage); True when a camera got footage."""
    from . import footage_blender

    first = footage_blender.first_scene_frame_of(context.active_object, context.scene)
    try:
        result = footage_blender.show_take_footage(
            context.scene, bpy.path.abspath(take_dir), first, masks, footage_alpha, mask_alpha
        )
    except expected_errors() as exc:
        operator.report({failure}, str(exc))
        return False
    for note in result["notes"]:
        operator.report({"WARNING"}, note)
    if not result["cameras"]:
        operator.report(
            {"WARNING"}, "No calibrated camera got footage; add the take's cameras with Add Calibrated Cameras"
        )
        return False
    missing = f"; no footage for {', '.join(result['missing'])}" if result["missing"] else ""
    operator.report({"INFO"}, f"Footage behind {len(result['cameras'])} cameras from frame {first}{missing}")
    return True


class MOCAP_OT_show_footage(bpy.types.Operator):
    """Show a take's footage (and the masks the capture made) behind each calibrated camera"""

    bl_idname = "mocap.show_footage"
    bl_label = "Show Footage"
    bl_options = {"REGISTER", "UNDO"}

    take_dir: StringProperty(
        name="Take Folder", subtype="DIR_PATH", description="TAKE_DIR that Capture wrote; empty: the active take's"
    )
    masks: BoolProperty(name="Masks", default=True, description="Show the capture's silhouettes over the footage")
    footage_alpha: FloatProperty(name="Footage Opacity", default=0.8, min=0.0, max=1.0, subtype="FACTOR")
    mask_alpha: FloatProperty(name="Mask Opacity", default=0.35, min=0.0, max=1.0, subtype="FACTOR")

    def invoke(self, context, event):
        from . import footage_blender

        if not self.take_dir:
            self.take_dir = footage_blender.take_dir_of(context.active_object) or ""
        return context.window_manager.invoke_props_dialog(self, width=420)

    def execute(self, context):
        from . import footage_blender

        take_dir = self.take_dir or footage_blender.take_dir_of(context.active_object)
        if not take_dir:
            self.report({"ERROR"}, "set the take folder (the active armature carries no captured take)")
            return {"CANCELLED"}
        done = show_footage(self, context, take_dir, self.masks, self.footage_alpha, self.mask_alpha)
        return {"FINISHED"} if done else {"CANCELLED"}


classes = (MOCAP_OT_show_footage,)

register, unregister = bpy.utils.register_classes_factory(classes)
