"""Root translation from silhouettes: rays, triangulation, pose-aware refinement, tracks."""

from __future__ import annotations

import numpy as np
import pytest
from support import ASSETS

from pipeline.cameras.calibration import load_calibration
from pipeline.cameras.camera import Camera
from pipeline.capture.footage import QualityRecord
from pipeline.capture.root_tracking import (
    RootRefiner,
    RootTracker,
    body_points_from_pose,
    closest_point_to_rays,
    observations_from_points,
    observe_mask,
    ray_distances,
    triangulate_centroids,
    world_to_asf_root,
)
from pipeline.core.axes import asf_to_world
from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import load_motion
from pipeline.motion.kinematics import forward_kinematics, root_translation

BUNDLED = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
# Where the bundled rig's optical axes meet, on the floor: its capture volume.
BUNDLED_CENTRE = np.array([-0.9, 0.0, 0.0])


def look_at(name, centre, target, size, f, dist=()):
    forward = np.asarray(target, float) - centre
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward])
    K = [[f, 0, size[0] / 2 - 0.5 + 3.0], [0, f * 1.001, size[1] / 2 - 0.5 - 2.0], [0, 0, 1]]
    return Camera(name, size, K, np.array(dist, float), R, -R @ centre)


def random_rig(seed, n=None):
    rng = np.random.default_rng(seed)
    n = n or int(rng.integers(3, 7))
    cams = []
    for k in range(n):
        angle = 2 * np.pi * k / n + rng.uniform(-0.4, 0.4)
        radius = rng.uniform(3.0, 6.0)
        centre = np.array([radius * np.cos(angle), radius * np.sin(angle), rng.uniform(0.8, 2.5)])
        size = [(640, 480), (1280, 720), (720, 1280), (1088, 1920)][int(rng.integers(4))]
        f = rng.uniform(0.9, 1.4) * max(size) * (radius / 4.5)
        dist = (rng.uniform(-0.2, 0.1), rng.uniform(-0.05, 0.05), 0.0, 0.0, 0.0)
        cams.append(look_at(f"r{k}", centre, rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.9], size, f, dist))
    return cams


def body_cloud(seed, n=3000):
    """A person-sized cloud relative to its root (hips), world axes: torso, head, limbs."""
    rng = np.random.default_rng(seed)
    parts = [
        ((0, 0, 0.3), (0.17, 0.12, 0.3)),
        ((0, 0, 0.78), (0.1, 0.1, 0.12)),
        ((0.1, 0, -0.45), (0.08, 0.08, 0.45)),
        ((-0.1, 0, -0.45), (0.08, 0.08, 0.45)),
        ((0.35, 0, 0.45), (0.3, 0.05, 0.05)),
        ((-0.25, 0.1, 0.2), (0.05, 0.05, 0.3)),
    ]
    pts = []
    for centre, radii in parts:
        u = rng.normal(size=(n // len(parts), 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        pts.append(np.asarray(centre) + u * radii * rng.uniform(0.6, 1.0, (len(u), 1)))
    pts = np.concatenate(pts)
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    return pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T


def test_closest_point_to_rays_exact_and_weighted():
    rng = np.random.default_rng(0)
    target = rng.normal(size=3)
    origins = rng.normal(size=(5, 3)) * 4
    dirs = target - origins
    assert np.allclose(closest_point_to_rays(origins, dirs), target, atol=1e-9)
    assert np.allclose(ray_distances(target, origins, dirs), 0, atol=1e-9)
    # Two skew rays: the midpoint of their common perpendicular; weights pull towards one.
    o = np.array([[0, 0, 0], [0, 0, 1.0]])
    d = np.array([[1, 0, 0], [0, 1.0, 0]])
    assert np.allclose(closest_point_to_rays(o, d), [0, 0, 0.5])
    assert closest_point_to_rays(o, d, weights=[3, 1])[2] == pytest.approx(0.25)
    with pytest.raises(PipelineError, match="parallel"):
        closest_point_to_rays(o, [[1, 0, 0], [1, 0, 0]])


@pytest.mark.parametrize("rig", ["bundled", 11, 12, 13])
def test_triangulation_through_distorting_rigs_and_one_bad_view(rig):
    cams = load_calibration(BUNDLED) if rig == "bundled" else random_rig(rig, n=4)
    base = BUNDLED_CENTRE if rig == "bundled" else np.zeros(3)
    point = base + [0.2, -0.3, 1.0]
    centroids = {c.name: c.project(point) for c in cams}
    tri = triangulate_centroids(cams, centroids)
    assert np.linalg.norm(tri.point - point) < 1e-6
    bad = dict(centroids)
    bad[cams[1].name] = centroids[cams[1].name] + [150.0, 60.0]
    tri = triangulate_centroids(cams, bad)
    assert cams[1].name not in tri.inliers
    assert np.linalg.norm(tri.point - point) < 1e-6
    # Only one view: no triangulation.
    assert triangulate_centroids(cams, {cams[0].name: centroids[cams[0].name]}) is None


@pytest.mark.parametrize("rig", ["bundled", 21, 22, 23, 24])
def test_refinement_recovers_root_from_projected_clouds(rig):
    cams = load_calibration(BUNDLED) if rig == "bundled" else random_rig(rig)
    base = BUNDLED_CENTRE if rig == "bundled" else np.zeros(3)
    seed = 7 if rig == "bundled" else rig
    rng = np.random.default_rng(seed)
    body = body_cloud(seed)
    root = base + [*rng.uniform(-0.3, 0.3, 2), 0.95]
    obs = observations_from_points(cams, body + root)
    for use in ("box", "centroid", "both"):
        fit = RootRefiner(use=use).fit(cams, obs, body, initial=root + [0.3, -0.25, 0.2])
        assert np.linalg.norm(fit.position - root) < 0.01, use
        assert fit.dropped == []
    # One view missing, and then another view wrong by 80 px: still within 1 cm.
    obs_missing = dict(obs)
    obs_missing[cams[0].name] = None
    fit = RootRefiner().fit(cams, obs_missing, body, initial=root + [0.3, 0.2, -0.1])
    assert np.linalg.norm(fit.position - root) < 0.01
    assert cams[0].name not in fit.used
    if len(cams) >= 4:
        wrong = observations_from_points(cams, body + root)
        wrong[cams[2].name].box = wrong[cams[2].name].box + [80.0, 30.0, 80.0, 30.0]
        fit = RootRefiner().fit(cams, wrong, body, initial=root)
        assert fit.dropped == [cams[2].name]
        assert np.linalg.norm(fit.position - root) < 0.01


def test_single_view_still_places_the_body():
    cams = random_rig(31, n=3)
    body = body_cloud(31)
    root = np.array([0.1, 0.2, 0.9])
    obs = observations_from_points(cams[:1], body + root)
    fit = RootRefiner().fit(cams, obs, body, initial=root + [0.2, 0.2, 0.0])
    # Depth from one view comes from the box size alone: worse, but still close.
    assert np.linalg.norm(fit.position - root) < 0.01


def test_clipped_box_sides_are_ignored():
    cams = random_rig(41, n=4)
    body = body_cloud(41)
    root = np.array([0.0, 0.0, 0.95])
    obs = observations_from_points(cams, body + root)
    o = obs[cams[0].name]
    o.valid_sides[:] = [True, False, True, True]  # the head is cut off at the top
    o.box = o.box + [0, 50.0, 0, 0]  # where the visible part starts
    fit = RootRefiner().fit(cams, obs, body, initial=root + 0.2)
    assert np.linalg.norm(fit.position - root) < 0.01


def test_observe_mask_box_and_border():
    m = np.zeros((40, 60), np.uint8)
    m[10:20, 5:15] = 255
    o = observe_mask(m)
    assert np.allclose(o.box, [4.5, 9.5, 14.5, 19.5])
    assert np.allclose(o.centroid, [9.5, 14.5])
    assert not o.clipped
    m[0:20, 50:60] = 255
    o = observe_mask(m)
    assert o.valid_sides.tolist() == [True, False, False, True]
    assert observe_mask(np.zeros((5, 5))) is None


@pytest.fixture(scope="module")
def walk():
    skel, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    return skel, motion.select(np.arange(0, 60, 6))


def test_track_from_rendered_masks_and_asf_roundtrip(walk):
    """Masks drawn from projected body points (dense enough to be filled silhouettes) at
    positions of a real walk; the track must return the walk's own AMC translation."""
    import cv2

    skel, motion = walk
    cams = [c.scaled(0.5) for c in load_calibration(BUNDLED)]
    pose = forward_kinematics(skel, motion)
    # Put the walk in the middle of the rig's capture volume.
    shift = BUNDLED_CENTRE - asf_to_world(pose.starts[:, 0]).mean(axis=0) * [1, 1, 0]
    roots_world = asf_to_world(pose.starts[:, 0]) + shift
    rng = np.random.default_rng(5)
    frames, bodies = [], {}
    for i, number in enumerate(motion.frame_ids):
        body = body_points_from_pose(pose, i, samples_per_bone=30)
        body = body + rng.normal(0, 0.03, body.shape)  # flesh around the bones
        bodies[int(number)] = body
        masks = {}
        for cam in cams:
            uv = cam.project(body + roots_world[i])
            mask = np.zeros((cam.height, cam.width), np.uint8)
            for u, v in np.round(uv).astype(int):
                cv2.circle(mask, (u, v), 2, 255, -1)
            masks[cam.name] = mask
        if i == 3:
            masks[cams[1].name] = None  # a dropped frame in one camera
        frames.append((int(number), masks))
    quality = QualityRecord()
    tracker = RootTracker()
    track = tracker.track(cams, frames, body_points=lambda f: bodies[f], quality=quality)
    assert track.method == ["refined"] * len(frames)
    err = np.linalg.norm(track.positions - roots_world, axis=1)
    assert err.max() < 0.01
    assert cams[1].name not in track.used[3]
    # Back to the AMC root translation: undo the shift, compare with the take's own.
    asf = world_to_asf_root(track.positions - shift, skel.scale)
    truth = root_translation(skel, motion)
    assert np.abs(asf - truth).max() * skel.scale < 0.01
    assert np.allclose(asf_to_world(world_to_asf_root(roots_world, skel.scale) * skel.scale), roots_world)


def test_track_without_pose_and_lost_frames():
    cams = random_rig(51, n=3)
    body = body_cloud(51)
    root = np.array([0.2, -0.1, 0.9])
    masks = {}
    for cam in cams:
        mask = np.zeros((cam.height, cam.width), np.uint8)
        uv = np.round(cam.project(body + root)).astype(int)
        ok = cam.in_image(uv)
        mask[uv[ok, 1], uv[ok, 0]] = 255
        masks[cam.name] = mask
    empty = {c.name: None for c in cams}
    track = RootTracker().track(cams, [(1, masks), (2, empty)])
    assert track.method == ["triangulated", "lost"]
    assert np.linalg.norm(track.centres[0] - (root + body.mean(axis=0))) < 0.1
    assert np.all(np.isnan(track.positions[1]))
    # With the body, a lost frame stays lost (no view), and the found one is refined.
    track = RootTracker().track(cams, [(1, masks), (2, empty)], body_points=body)
    assert track.method == ["refined", "lost"]
    assert np.linalg.norm(track.positions[0] - root) < 0.01


@pytest.mark.parametrize("rig", ["bundled", 61])
def test_refinement_on_rasterised_mesh_silhouettes(rig):
    """A real body mesh (A-pose, turned and moved) rendered by the project's rasteriser at
    1/4 resolution, then the root found from the masks and the mesh's vertices: < 1 cm."""
    from pipeline.render.raster import RasterRenderer
    from pipeline.scan.pointcloud import read_mesh

    verts, faces = read_mesh(ASSETS / "actors" / "male.obj")
    body = asf_to_world(verts - verts.mean(axis=0))  # +Y up → Z up; root = vertex mean
    cams = load_calibration(BUNDLED) if rig == "bundled" else random_rig(rig, n=4)
    renderer = RasterRenderer(cams, scale=0.25)
    cams = renderer.cameras
    base = BUNDLED_CENTRE if rig == "bundled" else np.zeros(3)
    rng = np.random.default_rng(3)
    tracker = RootTracker()
    for _ in range(3):
        yaw = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        posed = body @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        root = base + [*rng.uniform(-0.3, 0.3, 2), -posed[:, 2].min()]
        masks = dict(zip([c.name for c in cams], renderer.render(posed + root, faces)))
        position, _, fit, how = tracker.locate(cams, masks, posed)
        assert how == "refined" and fit.dropped == []
        assert np.linalg.norm(position - root) < 0.01
