"""Colour frames (``render_rgb``) of both renderers: the masks are the silhouettes', the
background shows through everywhere else, the nearest surface wins, and the rasteriser
and Workbench agree on the shading."""

import numpy as np
import pytest
from support import run_bpy
from support.scenes import RIG, actor_on_floor, box_mesh, look_at, noise_backgrounds, random_rig

from pipeline.cameras.calibration import load_calibration
from pipeline.cameras.camera import Camera
from pipeline.core.errors import PipelineError
from pipeline.render.raster import (
    AMBIENT,
    LIGHT_FROM_CAMERA,
    RasterRenderer,
    is_closed_and_oriented,
    shade_faces,
    triangulate,
)


@pytest.mark.parametrize("rig", ["bundled", "random"])
def test_masks_equal_render_and_background_shows_outside(rig):
    cams = load_calibration(RIG) if rig == "bundled" else random_rig(3)
    renderer = RasterRenderer(cams, scale=1 / 8 if rig == "bundled" else 1.0)
    verts, faces = actor_on_floor("female", turn_deg=75)
    backgrounds = noise_backgrounds(renderer.cameras)
    colours = np.random.default_rng(2).integers(30, 230, (len(verts), 3))
    masks, images = renderer.render_rgb(verts, faces, backgrounds, colours)
    for mask, ref, image, background in zip(masks, renderer.render(verts, faces), images, backgrounds):
        np.testing.assert_array_equal(mask, ref)
        assert image.shape == background.shape and image.dtype == np.uint8
        outside = mask == 0
        np.testing.assert_array_equal(image[outside], background[outside])
        assert (mask > 0).sum() > 100
        # Inside, the actor's shades replace the noise (which would match by chance rarely).
        assert (image[mask > 0] != background[mask > 0]).any(axis=-1).mean() > 0.95


def test_nearest_surface_wins_and_colours_follow_the_vertices():
    R, t = look_at([0.0, -4.0, 1.0], [0.0, 0.0, 1.0])
    cam = Camera("c", (120, 90), [[100, 0, 60], [0, 100, 45], [0, 0, 1]], [-0.2, 0.05, 0, 0], R, t)
    near_v, near_f = box_mesh([-0.3, -1.2, 0.7], [0.3, -0.8, 1.3])  # in front (camera at y = -4)
    far_v, far_f = box_mesh([-0.8, 0.5, 0.2], [0.8, 1.0, 1.8])
    # The far box listed first, so painter's order would be wrong if depth were ignored.
    verts = np.concatenate([far_v, near_v])
    faces = np.concatenate([far_f, near_f + len(far_v)])
    colours = np.array([[200, 30, 30]] * len(far_v) + [[30, 30, 200]] * len(near_v))
    (mask,), (image,) = RasterRenderer([cam]).render_rgb(verts, faces, None, colours)
    (near_mask,) = RasterRenderer([cam]).render(near_v, near_f)
    (far_mask,) = RasterRenderer([cam]).render(far_v, far_f)
    both = (near_mask > 0) & (far_mask > 0)
    assert both.sum() > 200
    px = image[both].astype(int)
    assert (px[:, 2] > px[:, 0]).all()  # blue box in front everywhere they overlap
    only_far = (far_mask > 0) & (near_mask == 0)
    px = image[only_far].astype(int)
    assert (px[:, 0] > px[:, 2]).all()
    np.testing.assert_array_equal(mask > 0, (near_mask > 0) | (far_mask > 0))
    assert (image[mask == 0] == (128, 128, 128)).all()  # the default background


def test_lambert_shading_lit_from_the_camera():
    cam = Camera("c", (100, 100), [[80, 0, 50], [0, 80, 50], [0, 0, 1]])
    # One triangle facing the light exactly, one seen edge-on by it (camera coords = world).
    light = LIGHT_FROM_CAMERA
    u = np.cross(light, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(light, u)
    facing = np.array([[0, 0, 3], [0, 0, 3] + u, [0, 0, 3] + w])
    edge_on = np.array([[0, 0, 3], [0, 0, 3] + light, [0, 0, 3] + u])
    verts = np.concatenate([facing, edge_on])
    base = np.array([[200.0, 100.0, 50.0]] * 2)
    shade = shade_faces(verts, np.array([[0, 1, 2], [3, 4, 5]]), cam, base)
    np.testing.assert_allclose(shade[0], base[0], atol=0.5)
    np.testing.assert_allclose(shade[1], AMBIENT * base[1], atol=0.5)
    # Two-sided: the back of a triangle is lit like its front.
    back = shade_faces(verts, np.array([[0, 2, 1]]), cam, base[:1])
    np.testing.assert_array_equal(back, shade[:1])


def test_closed_surfaces_are_recognised():
    _, quads = box_mesh([0, 0, 0], [1, 1, 1])
    faces = triangulate(quads)
    assert is_closed_and_oriented(faces)
    assert not is_closed_and_oriented(faces[1:])  # a hole
    flipped = faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not is_closed_and_oriented(flipped)  # inconsistent orientation


def test_bad_backgrounds_are_reported():
    cam = Camera("c", (10, 8), np.diag([5.0, 5.0, 1.0]))
    verts, faces = box_mesh([-1, -1, 3], [1, 1, 4])
    renderer = RasterRenderer([cam])
    with pytest.raises(PipelineError, match=r"\(8, 10, 3\) uint8"):
        renderer.render_rgb(verts, faces, [np.zeros((10, 8, 3), np.uint8)])
    with pytest.raises(PipelineError, match="1 cameras"):
        renderer.render_rgb(verts, faces, [np.zeros((8, 10, 3), np.uint8)] * 2)
    with pytest.raises(PipelineError, match="one row per vertex"):
        renderer.render_rgb(verts, faces, None, np.zeros((3, 3)))


@pytest.mark.bpy
def test_workbench_and_raster_colour_frames_agree():
    result = run_bpy("""
import sys
import numpy as np
from support.scenes import RIG, actor_on_floor, noise_backgrounds, random_rig
from pipeline.cameras.calibration import load_calibration
from pipeline.render.raster import RasterRenderer
from pipeline.render.render_bpy import BpyRenderer
out = []
verts, faces = actor_on_floor("male", turn_deg=30)
colours = np.where(verts[:, 2:3] > 1.0, [[210, 160, 130]], [[60, 80, 150]])
for cams, scale in ((load_calibration(RIG), 1 / 8), (random_rig(5, 3), 1.0)):
    with BpyRenderer(cams, scale) as bp:
        backgrounds = noise_backgrounds(bp.cameras)
        masks, images = bp.render_rgb(verts, faces, backgrounds, colours)
        silhouettes = bp.render(verts, faces)
    raster_masks, raster_images = RasterRenderer(cams, scale).render_rgb(verts, faces, backgrounds,
                                                                          colours)
    for m, s, im, bg, rm, rim in zip(masks, silhouettes, images, backgrounds, raster_masks,
                                     raster_images):
        both = (m > 0) & (rm > 0)
        diff = np.abs(im.astype(int) - rim.astype(int))[both]
        out.append({"same_mask": bool((m == s).all()),
                    "background": bool((im[m == 0] == bg[m == 0]).all()),
                    "iou": float(both.sum() / ((m > 0) | (rm > 0)).sum()),
                    "area": int(both.sum()), "mad": float(diff.mean()),
                    "p90": float(np.percentile(diff.max(axis=1), 90)),
                    "contrast": float(np.abs(rim.astype(int) - bg.astype(int))[both].mean())})
emit(out)
""")
    assert len(result) == 7
    for view in result:
        assert view["same_mask"] and view["background"]
        assert view["area"] > 150 and view["iou"] > 0.97
        # Both draw the same flat shade per triangle; they differ only where the two
        # rasterisers give a pixel to different neighbouring triangles (the resampled
        # Workbench render is off by a few hundredths of a pixel) and by the 8-bit sRGB
        # round trip (<= 1 level). Measured 0.5-1.7 levels; a wrong light, colour space
        # or occlusion costs tens of levels (the actor vs noise contrast is ~80).
        assert view["mad"] < 4.0, view
        assert view["p90"] < 25, view
        assert view["contrast"] > 40
