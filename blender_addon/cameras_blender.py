"""Blender cameras that project like calibrated ones (workers of ops_cameras).

Blender's resolution and pixel aspect belong to the scene, not the camera, so each
camera object keeps its calibration (size, K, distortion and the extrinsics it was made
with) in the custom property ``mocap_calibration``; :func:`use_camera` makes a camera the
scene camera and sets the scene to its resolution. The property also marks the camera as
calibrated: adding cameras again updates those of the same name in place, and exporting
writes only them (Blender's default camera, or one the user made, has no calibration to
write), reading K, distortion and size from the property and the pose from matrix_world
(the stored extrinsics are kept, to the last digit, while the camera has not been moved).
"""

from __future__ import annotations

import bpy
import numpy as np

from ._core import pipeline_module

PROP = "mocap_calibration"
COLLECTION = "Calibrated Cameras"
# matrix_world is single precision: a camera "has not moved" within this tolerance.
_MOVED_TOL = 1e-5


def _camera_module():
    return pipeline_module("cameras.camera")


def _render_module():
    return pipeline_module("render.render_bpy")


def store_calibration(obj, camera, order: int) -> None:
    obj[PROP] = {
        "name": camera.name,
        "order": int(order),
        "width": int(camera.width),
        "height": int(camera.height),
        "K": [float(v) for v in camera.K.ravel()],
        "dist": [float(v) for v in camera.dist],
        "R": [float(v) for v in camera.R.ravel()],
        "t": [float(v) for v in camera.t],
    }


def stored_calibration(obj):
    """The calibrated Camera stored on ``obj`` as imported, or None."""
    data = obj.get(PROP)
    if data is None:
        return None
    camera = _camera_module().Camera
    return camera(
        str(data["name"]),
        (int(data["width"]), int(data["height"])),
        np.reshape(list(data["K"]), (3, 3)),
        list(data["dist"]),
        np.reshape(list(data["R"]), (3, 3)),
        list(data["t"]),
    )


def calibrated_cameras(scene) -> list:
    """The camera objects of ``scene`` made by :func:`add_calibrated_cameras` (they carry
    the calibration property), in calibration order; Blender's own cameras are not among them."""
    return [o for o in scene_cameras(scene) if o.get(PROP) is not None]


def add_calibrated_cameras(scene, cameras, collection_name: str = COLLECTION):
    """One Blender camera object per calibrated camera, in a collection of ``scene``.

    A calibrated camera of the same name already in the scene (added before, perhaps from
    an earlier calibration of the same rig) is updated in place: its pose, lens and stored
    calibration become the new ones, and it stays where the user put it. The first camera
    becomes the scene camera, with the scene set to its resolution. Returns the objects in
    calibration order and how many of them were updated rather than added.
    """
    existing = {}
    for obj in calibrated_cameras(scene):
        existing.setdefault(str(obj[PROP]["name"]), obj)
    collection = None
    objects, updated = [], 0
    for order, camera in enumerate(cameras):
        obj = existing.get(camera.name)
        if obj is not None:
            updated += 1
        else:
            if collection is None:
                collection = bpy.data.collections.get(collection_name)
                if collection is None or collection.name not in scene.collection.children:
                    collection = bpy.data.collections.new(collection_name)
                    scene.collection.children.link(collection)
            obj = bpy.data.objects.new(camera.name, bpy.data.cameras.new(camera.name))
            collection.objects.link(obj)
        _render_module().configure_camera_object(obj, camera)
        store_calibration(obj, camera, order)
        objects.append(obj)
    if objects:
        use_camera(scene, objects[0])
    return objects, updated


def use_camera(scene, obj) -> None:
    """Make ``obj`` the scene camera and give the scene its resolution and pixel aspect."""
    scene.camera = obj
    camera = stored_calibration(obj)
    if camera is not None:
        params = _camera_module().blender_camera_parameters(camera.K, camera.size)
        _render_module().apply_render_settings(scene, params)


def camera_from_object(obj, scene):
    """The calibrated Camera that ``obj`` stands for, as it is now in the scene."""
    cam_mod = _camera_module()
    matrix = np.array(obj.matrix_world, dtype=float)
    stored = stored_calibration(obj)
    if stored is None:
        # A camera made in Blender: read K off its lens and the scene's resolution.
        render = scene.render
        pct = render.resolution_percentage / 100.0
        params = cam_mod.BlenderCameraParameters(
            int(round(render.resolution_x * pct)),
            int(round(render.resolution_y * pct)),
            render.pixel_aspect_x,
            render.pixel_aspect_y,
            obj.data.sensor_fit,
            obj.data.sensor_width,
            obj.data.sensor_height,
            obj.data.lens,
            obj.data.shift_x,
            obj.data.shift_y,
        )
        R, t = cam_mod.extrinsics_from_blender(matrix)
        return cam_mod.Camera(
            obj.name, (params.resolution_x, params.resolution_y), cam_mod.intrinsics_from_blender(params), [], R, t
        )
    expected = cam_mod.blender_matrix_world(stored.R, stored.t)
    if np.abs(matrix - expected).max() <= _MOVED_TOL * max(1.0, np.abs(expected).max()):
        return stored
    R, t = cam_mod.extrinsics_from_blender(matrix)
    return stored.replace(R=R, t=t)


def scene_cameras(scene):
    """Camera objects of ``scene``: imported ones in calibration order, then the rest."""
    objs = [o for o in scene.objects if o.type == "CAMERA"]

    def key(o):
        data = o.get(PROP)
        return (0, int(data["order"]), o.name) if data is not None else (1, 0, o.name)

    return sorted(objs, key=key)


def load_into_scene(scene, filepath):
    """The cameras of a calibration file into ``scene`` (see :func:`add_calibrated_cameras`):
    (objects, how many were updated in place)."""
    calibration = pipeline_module("cameras.calibration")
    cameras = calibration.load_calibration(filepath)
    name = f"{COLLECTION} ({bpy.path.basename(str(filepath))})"
    return add_calibrated_cameras(scene, cameras, collection_name=name)


def export_scene_cameras(scene, filepath, kind=None):
    """Write the scene's calibrated cameras (see :func:`calibrated_cameras`) to a calibration
    file, each as it is now placed; returns how many were written."""
    calibration = pipeline_module("cameras.calibration")
    errors = pipeline_module("core.errors")
    objs = calibrated_cameras(scene)
    if not objs:
        raise errors.PipelineError(
            "the scene has no calibrated cameras to export (add them with Add Calibrated Cameras; "
            "cameras made in Blender are not exported)"
        )
    cameras = [camera_from_object(o, scene) for o in objs]
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        # The same file imported twice: Blender's object names are unique, use those.
        cameras = [c.replace(name=o.name) for c, o in zip(cameras, objs)]
    calibration.save_calibration(filepath, cameras, kind=kind)
    return len(cameras)
