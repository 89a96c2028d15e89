import numpy as np
import pytest
from support import ASSETS, run_bpy

from pipeline.cameras.calibration import load_calibration
from pipeline.cameras.camera import Camera
from pipeline.core.errors import PipelineError
from pipeline.render.render_bpy import choose_oversample, fit_view, misalignment

# Shared by the bpy children: the bundled actor on the floor, IoU, and a look-at camera.
_HELPERS = """
import sys
import numpy as np
from support.scenes import actor_on_floor, iou, look_at
from pipeline.cameras.calibration import load_calibration
from pipeline.cameras.camera import Camera
from pipeline.render.raster import RasterRenderer
from pipeline.render.render_bpy import BpyRenderer
RIG = load_calibration("assets/calib/pose2sim_Calib_scene.toml")
"""


@pytest.mark.bpy
def test_workbench_and_raster_silhouettes_agree_on_the_bundled_rig():
    result = run_bpy(
        _HELPERS
        + """
out = {"iou": [], "outside": [], "area": [], "scenes": None}
n_scenes = len(bpy.data.scenes)
with BpyRenderer(RIG, scale=1 / 8) as bp:
    raster = RasterRenderer(RIG, scale=1 / 8)
    for name, turn in (("male", 30), ("female", 200)):
        verts, faces = actor_on_floor(name, turn)
        masks = bp.render(verts, faces)
        for cam, a, b in zip(bp.cameras, masks, raster.render(verts, faces)):
            out["iou"].append(float(iou(a, b)))
            out["area"].append(int((a > 0).sum()))
            assert a.dtype == np.uint8 and set(np.unique(a)) <= {0, 255}
            uv = np.rint(cam.project(verts)).astype(int)
            uv = uv[cam.in_image(uv)]
            # Vertices lie on the surface: at most a pixel off the silhouette's edge.
            grown = np.zeros((a.shape[0] + 2, a.shape[1] + 2), bool)
            for dy in range(3):
                for dx in range(3):
                    grown[dy:dy + a.shape[0], dx:dx + a.shape[1]] |= a > 0
            out["outside"].append(int((~grown[uv[:, 1] + 1, uv[:, 0] + 1]).sum()))
    out["scenes"] = len(bpy.data.scenes) - n_scenes
    out["shape"] = list(masks[0].shape)
# The whole-frame variant (no crop to the mesh's region) agrees as well.
with BpyRenderer(RIG, scale=1 / 8, crop=False) as whole:
    out["whole_iou"] = [float(iou(a, b)) for a, b in
                        zip(whole.render(verts, faces), raster.render(verts, faces))]
out["after_close"] = len(bpy.data.scenes) - n_scenes
emit(out)
"""
    )
    assert result["shape"] == [240, 136]
    assert result["scenes"] == 1 and result["after_close"] == 0
    assert min(result["area"]) > 500
    assert min(result["iou"]) >= 0.98, result["iou"]
    assert max(result["outside"]) == 0, result["outside"]
    assert min(result["whole_iou"]) >= 0.98, result["whole_iou"]


@pytest.mark.bpy
def test_strong_lens_non_square_pixels_and_mesh_updates():
    result = run_bpy(
        _HELPERS
        + """
R, t = look_at([2.6, -2.2, 1.4], [0.0, 0.0, 0.9])
cams = [Camera("wide", (180, 240), [[150, 0, 95], [0, 135, 110], [0, 0, 1]],
               [-0.3, 0.08, 0.002, -0.001, 0.0], R, t),
        Camera("plain", (240, 160), [[260, 0, 100], [0, 300, 90], [0, 0, 1]], [], R, t)]
verts, faces = actor_on_floor("male", 60)
out = {}
with BpyRenderer(cams) as bp:
    ref = RasterRenderer(cams).render(verts, faces)
    got = bp.render(verts, faces)
    out["oversample"] = list(bp.last_oversample)
    out["iou"] = [float(iou(a, b)) for a, b in zip(got, ref)]
    # Moving the vertices (same faces) moves the silhouette.
    moved = verts + [0.0, 0.0, 0.3]
    got2 = bp.render(moved, faces)
    ref2 = RasterRenderer(cams).render(moved, faces)
    out["moved_iou"] = [float(iou(a, b)) for a, b in zip(got2, ref2)]
    out["moved_changed"] = [float(iou(a, b)) for a, b in zip(got, got2)]
    # New topology: a box far from the actor; and nothing at all in view.
    box_v = np.array([[x, y, z] for x in (0, 0.5) for y in (0, 0.5) for z in (0, 0.5)])
    box_f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
             [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    got3 = bp.render(box_v, box_f)
    ref3 = RasterRenderer(cams).render(box_v, box_f)
    out["box_iou"] = [float(iou(a, b)) for a, b in zip(got3, ref3)]
    out["behind"] = [int(m.sum()) for m in bp.render(box_v + [20.0, -20.0, 0.0], box_f)]
    try:
        BpyRenderer(cams, oversample=2)
        out["even"] = "accepted"
    except Exception as exc:
        out["even"] = type(exc).__name__
emit(out)
"""
    )
    assert min(result["iou"]) >= 0.98, result
    # The wide lens needed a finer render; the distortion-free camera did not.
    assert result["oversample"][0] > 1 and result["oversample"][1] == 1
    assert min(result["moved_iou"]) >= 0.98, result
    assert max(result["moved_changed"]) < 0.9, result
    assert min(result["box_iou"]) >= 0.98, result
    assert result["behind"] == [0, 0]
    assert result["even"] == "PipelineError"


def test_fit_view_puts_virtual_samples_on_real_pixel_centres():
    cam = load_calibration(ASSETS / "calib" / "pose2sim_Calib_scene.toml")[2].scaled(1 / 8)
    xy = cam.undistort_pixels(cam.pixel_grid())
    box = (30, 60, 90, 180)
    for k in (1, 3):
        virtual, map_x, map_y = fit_view(cam, xy, box, oversample=k)
        assert map_x.shape == (121, 61)
        # Within a few hundredths of a real pixel of a virtual pixel centre...
        assert np.abs(map_x - np.rint(map_x)).max() / k < 0.2
        assert misalignment(map_x, map_y, k) < 0.03
        # ...every sample inside the virtual image...
        assert map_x.min() >= -0.5 and map_x.max() < virtual.width - 0.5
        assert map_y.min() >= -0.5 and map_y.max() < virtual.height - 0.5
        # ...and the map is the virtual camera's projection of the real pixels' rays.
        origin, rays = cam.rays(np.array([[30.0, 60.0], [90.0, 180.0]]))
        uv = virtual.project(origin + 2.5 * rays)
        np.testing.assert_allclose(uv, [[map_x[0, 0], map_y[0, 0]], [map_x[-1, -1], map_y[-1, -1]]], atol=1e-3)
    with pytest.raises(PipelineError, match="odd"):
        fit_view(cam, xy, box, oversample=2)


def test_fit_view_is_exact_without_distortion():
    cam = Camera("c", (64, 48), [[50, 0, 30.2], [0, 55, 20.7], [0, 0, 1]])
    virtual, map_x, map_y = fit_view(cam, cam.undistort_pixels(cam.pixel_grid()), (0, 0, 63, 47), oversample=3)
    np.testing.assert_allclose(map_x, np.rint(map_x), atol=1e-4)
    np.testing.assert_allclose(np.diff(map_x, axis=1), 3, atol=1e-4)


def test_choose_oversample():
    assert choose_oversample(0.01, 0.04) == 1
    assert choose_oversample(0.1, 0.04) == 7  # 1/(4·7) ≈ 0.036 px
    assert choose_oversample(0.1, 0.001, most=9) == 9
    assert choose_oversample(0.1, 0.04) % 2 == 1
