"""Scenes the render tests share: the bundled actor on the floor, a box, look-at cameras,
random rigs, noise backgrounds, and the IoU of two masks."""

import numpy as np

from pipeline.cameras.camera import Camera
from pipeline.core.axes import asf_to_world
from pipeline.render.raster import triangulate
from pipeline.scan.pointcloud import read_obj

from . import ASSETS


def actor_on_floor(name="male", turn_deg=0.0):
    """A bundled actor in the calibration world: ASF→world, turned about z, feet at z = 0."""
    v, f = read_obj(ASSETS / "actors" / f"{name}.obj")
    world = asf_to_world(v)
    a = np.radians(turn_deg)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    world = world @ rz.T
    world[:, 2] -= world[:, 2].min()
    return world, f


def box_mesh(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    verts = lo + corners * (hi - lo)
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return verts, triangulate(quads)


def look_at(eye, target, up=(0, 0, 1)):
    """World-to-camera R, t of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def iou(a, b):
    a, b = a > 0, b > 0
    return (a & b).sum() / max((a | b).sum(), 1)


RIG = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def random_rig(seed, n=4, sizes=((160, 120), (120, 160), (144, 144)), focal=(0.9, 1.4)):
    """Cameras 2.5-4 m from the origin looking at it, random intrinsics and distortion;
    ``focal`` is the range of the focal length in units of the image's larger side."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        a = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(2.5, 4.0)
        eye = [r * np.cos(a), r * np.sin(a), rng.uniform(0.8, 2.0)]
        R, t = look_at(eye, [0, 0, rng.uniform(0.7, 1.0)])
        w, h = (int(v) for v in sizes[rng.integers(len(sizes))])
        f = rng.uniform(*focal) * max(w, h)
        K = [
            [f, 0, w / 2 + rng.uniform(-0.03, 0.03) * w],
            [0, f * rng.uniform(0.98, 1.02), h / 2 + rng.uniform(-0.03, 0.03) * h],
            [0, 0, 1],
        ]
        dist = [
            rng.uniform(-0.3, 0.1),
            rng.uniform(-0.05, 0.1),
            rng.uniform(-2e-3, 2e-3),
            rng.uniform(-2e-3, 2e-3),
            0.0,
        ]
        cams.append(Camera(f"cam{i}", (w, h), K, dist, R, t))
    return cams


def noise_backgrounds(cameras, seed=1):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8) for c in cameras]
