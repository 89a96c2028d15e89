"""The "Mocap" tab of the 3D View sidebar."""

import bpy

# (operator idname, label, icon); operators register themselves in their own modules.
PANEL_OPERATORS = [
    ("import_anim.acclaim", "Import Acclaim", "IMPORT"),
    ("export_anim.acclaim", "Export Acclaim", "EXPORT"),
    ("mocap.capture", "Capture", "REC"),
    ("mocap.apply_take", "Apply Take", "ACTION"),
    ("mocap.show_footage", "Show Footage", "IMAGE_BACKGROUND"),
    ("export_anim.mocap_bvh", "Export Take BVH", "EXPORT"),
    ("export_scene.mocap_fbx", "Export Take FBX", "EXPORT"),
    ("mocap.add_calibrated_cameras", "Add Calibrated Cameras", "CAMERA_DATA"),
    ("mocap.export_calibrated_cameras", "Export Calibrated Cameras", "EXPORT"),
    ("mocap.use_calibrated_camera", "Use Calibrated Camera", "VIEW_CAMERA"),
    ("import_mesh.point_cloud", "Import Point Cloud", "POINTCLOUD_DATA"),
    ("mocap.build_actor", "Build Actor", "ARMATURE_DATA"),
    ("mocap.fit_actor", "Fit Actor to Take", "MOD_ARMATURE"),
]


class MOCAP_PT_main(bpy.types.Panel):
    bl_label = "Motion Capture"
    bl_idname = "MOCAP_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Mocap"

    def draw(self, context):
        column = self.layout.column(align=True)
        for idname, label, icon in PANEL_OPERATORS:
            column.operator(idname, text=label, icon=icon)


classes = (MOCAP_PT_main,)

register, unregister = bpy.utils.register_classes_factory(classes)
