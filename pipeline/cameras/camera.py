"""The calibrated camera: OpenCV pinhole + lens distortion, and the world it lives in.

Conventions (docs/conventions.md): ``x_cam = R @ X + t``; pixel centres sit at integer coordinates
(the centre of the top-left pixel is (0, 0), its outer corner (-0.5, -0.5)). The world of
calibration files is Z-up metres with the floor at z = 0; the actor lives in ASF space
(Y-up), brought over by the one fixed mapping :data:`ASF_TO_WORLD`.

This module also holds the pure maths of the Blender camera that projects like a
calibrated one (lens, sensor fit, shift, pixel aspect, matrix_world) so that the add-on
and the bpy renderer share it without either importing bpy here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core import PipelineError

# OpenCV accepts these distortion vector lengths: k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4
# [tau_x tau_y]]]].
DISTORTION_LENGTHS = (0, 4, 5, 8, 12, 14)

# Blender's camera looks down -Z with +Y up; OpenCV's looks down +Z with +Y down.
_CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0])

BLENDER_SENSOR_MM = 36.0


def is_rotation(matrix, tol: float = 1e-6) -> bool:
    m = np.asarray(matrix, dtype=float)
    return (
        m.shape == (3, 3)
        and np.all(np.isfinite(m))
        and np.allclose(m.T @ m, np.eye(3), atol=tol)
        and np.linalg.det(m) > 0
    )


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    ``size`` is (width, height) in pixels, ``K`` the 3×3 intrinsic matrix (no skew: OpenCV's
    projectPoints ignores it), ``dist`` the OpenCV distortion coefficients, ``R`` and ``t``
    the world-to-camera rotation and translation.
    """

    name: str
    size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        # Frozen dataclass: normalise the arrays through object.__setattr__ once, here.
        K = np.array(self.K, dtype=float).reshape(3, 3)
        dist = np.array(self.dist, dtype=float).ravel()
        R = np.array(self.R, dtype=float).reshape(3, 3)
        t = np.array(self.t, dtype=float).ravel()
        width, height = (int(round(v)) for v in self.size)
        problems = []
        if width <= 0 or height <= 0:
            problems.append(f"image size must be positive, got {width}x{height}")
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            problems.append(f"focal length must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or np.any(K[2] != (0.0, 0.0, 1.0)) or K[1, 0]:
            problems.append("K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
        if dist.size not in DISTORTION_LENGTHS:
            problems.append(f"distortion must have 4, 5, 8, 12 or 14 coefficients, got {dist.size}")
        if not is_rotation(R):
            problems.append("R is not a rotation matrix")
        if t.size != 3:
            problems.append(f"t must have 3 values, got {t.size}")
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(dist)) and np.all(np.isfinite(t))):
            problems.append("non-finite value in K, distortion or t")
        if problems:
            raise PipelineError(f"camera {self.name!r}: " + "; ".join(problems))
        for key, value in (("K", K), ("dist", dist), ("R", R), ("t", t)):
            value.setflags(write=False)
            object.__setattr__(self, key, value)
        object.__setattr__(self, "size", (width, height))

    # --- geometry -----------------------------------------------------------------------

    @property
    def width(self) -> int:
        return self.size[0]

    @property
    def height(self) -> int:
        return self.size[1]

    @property
    def centre(self) -> np.ndarray:
        """Optical centre in world coordinates, -Rᵀ t."""
        return -self.R.T @ self.t

    @property
    def rvec(self) -> np.ndarray:
        return cv2.Rodrigues(self.R)[0].ravel()

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    def to_camera(self, points) -> np.ndarray:
        """World points (..., 3) in camera coordinates (x right, y down, z forward)."""
        return np.asarray(points, dtype=float) @ self.R.T + self.t

    def project(self, points) -> np.ndarray:
        """Pixel coordinates (..., 2) of world points, exactly as ``cv2.projectPoints``.

        Points on the camera plane (z = 0) are mapped as OpenCV does (no division); points
        behind the camera are projected through the centre, as OpenCV does too, so callers
        that can see such points must clip first (see :mod:`pipeline.render.raster`).
        """
        points = np.asarray(points, dtype=float)
        return self.project_camera_points(self.to_camera(points))

    def project_camera_points(self, cam_points) -> np.ndarray:
        """Pixel coordinates of points already in camera coordinates."""
        cam_points = np.asarray(cam_points, dtype=float)
        shape = cam_points.shape[:-1]
        p = cam_points.reshape(-1, 3)
        if self.dist.size == 14:
            # The tilted-sensor model is rare; let OpenCV handle it rather than duplicate it.
            out, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), self.K, self.dist)
            return out.reshape(shape + (2,))
        z = p[:, 2]
        inv_z = np.divide(1.0, z, out=np.ones_like(z), where=z != 0)
        x = p[:, 0] * inv_z
        y = p[:, 1] * inv_z
        xd, yd = _distort(x, y, self.dist)
        out = np.empty((p.shape[0], 2))
        out[:, 0] = xd * self.K[0, 0] + self.K[0, 2]
        out[:, 1] = yd * self.K[1, 1] + self.K[1, 2]
        return out.reshape(shape + (2,))

    def undistort_pixels(self, pixels) -> np.ndarray:
        """Normalised undistorted image coordinates (x/z, y/z) of pixels (..., 2).

        Uses OpenCV's iterative undistortion run to convergence (its default stops after
        5 iterations, which is visibly off near the image corners of a strong lens).
        """
        pixels = np.asarray(pixels, dtype=float)
        shape = pixels.shape[:-1]
        flat = pixels.reshape(-1, 1, 2)
        if not self.has_distortion:
            out = (flat.reshape(-1, 2) - self.K[[0, 1], [2, 2]]) / self.K[[0, 1], [0, 1]]
            return out.reshape(shape + (2,))
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-10)
        out = cv2.undistortPointsIter(flat, self.K, self.dist, None, None, criteria)
        return out.reshape(shape + (2,))

    def rays(self, pixels) -> tuple[np.ndarray, np.ndarray]:
        """Back-project pixels (..., 2) to world rays: (origin (3,), unit directions (..., 3))."""
        xy = self.undistort_pixels(pixels)
        d_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        d_world = d_cam @ self.R  # (Rᵀ d)ᵀ = dᵀ R
        d_world /= np.linalg.norm(d_world, axis=-1, keepdims=True)
        return self.centre, d_world

    def pixel_grid(self) -> np.ndarray:
        """Centres of all pixels, shape (H, W, 2) as (u, v)."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        return np.stack([u, v], axis=-1)

    def in_image(self, pixels) -> np.ndarray:
        """Whether pixel coordinates fall inside the image (pixel edges at ±0.5)."""
        pixels = np.asarray(pixels, dtype=float)
        return (
            (pixels[..., 0] >= -0.5)
            & (pixels[..., 0] < self.width - 0.5)
            & (pixels[..., 1] >= -0.5)
            & (pixels[..., 1] < self.height - 0.5)
        )

    # --- derived cameras ----------------------------------------------------------------

    def scaled(self, s: float) -> Camera:
        """The same camera at resolution × s (rounded); K follows the pixel-centre convention.

        A pixel edge at u = -0.5 stays the image edge, so u' = sx (u + 0.5) - 0.5 with
        sx = W'/W (and likewise in y), which is also what cv2.resize assumes.
        """
        if not s > 0:
            raise PipelineError(f"camera {self.name!r}: scale must be positive, got {s}")
        width = max(1, int(round(self.width * s)))
        height = max(1, int(round(self.height * s)))
        return self.resized((width, height))

    def resized(self, size) -> Camera:
        """The same camera resampled to ``size`` = (W', H') pixels."""
        width, height = size
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
        K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
        return Camera(self.name, (width, height), K, self.dist, self.R, self.t)

    def cropped(self, box) -> Camera:
        """The camera that sees only the window ``box`` = (x0, y0, x1, y1) of this one's
        image (pixel indices, x1 and y1 excluded): same lens and pose, the principal point
        moved by the window's corner. Footage with columns missing is such a camera."""
        x0, y0, x1, y1 = (int(v) for v in box)
        if not (0 <= x0 < x1 <= self.width and 0 <= y0 < y1 <= self.height):
            raise PipelineError(
                f"camera {self.name!r}: window {x0},{y0}–{x1},{y1} is not inside its {self.width}x{self.height} image"
            )
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return Camera(self.name, (x1 - x0, y1 - y0), K, self.dist, self.R, self.t)

    def undistorted(self) -> Camera:
        return Camera(self.name, self.size, self.K, np.zeros(0), self.R, self.t)

    def replace(self, **changes) -> Camera:
        values = dict(name=self.name, size=self.size, K=self.K, dist=self.dist, R=self.R, t=self.t)
        values.update(changes)
        return Camera(**values)

    def allclose(self, other: Camera, atol: float = 1e-9) -> bool:
        """Same name, size and parameters (distortion compared after zero padding)."""
        n = max(self.dist.size, other.dist.size)
        pad = lambda d: np.pad(d, (0, n - d.size))  # noqa: E731
        return (
            self.name == other.name
            and self.size == other.size
            and np.allclose(self.K, other.K, atol=atol, rtol=0)
            and np.allclose(pad(self.dist), pad(other.dist), atol=atol, rtol=0)
            and np.allclose(self.R, other.R, atol=atol, rtol=0)
            and np.allclose(self.t, other.t, atol=atol, rtol=0)
        )

    def __repr__(self):
        return (
            f"Camera({self.name!r}, {self.width}x{self.height}, "
            f"f=({self.K[0, 0]:.1f}, {self.K[1, 1]:.1f}), "
            f"c=({self.K[0, 2]:.1f}, {self.K[1, 2]:.1f}), {self.dist.size} dist)"
        )


def _distort(x, y, dist):
    """OpenCV's rational + thin-prism distortion of normalised coordinates (no tilt).

    The operations follow OpenCV's own order so the result equals cv2.projectPoints to
    rounding.
    """
    if dist.size == 0:
        return x, y
    k = np.zeros(12)
    k[: dist.size] = dist
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a1 = 2 * x * y
    a2 = r2 + 2 * x * x
    a3 = r2 + 2 * y * y
    cdist = 1 + k[0] * r2 + k[1] * r4 + k[4] * r6
    icdist2 = 1.0 / (1 + k[5] * r2 + k[6] * r4 + k[7] * r6)
    xd = x * cdist * icdist2 + k[2] * a1 + k[3] * a2 + k[8] * r2 + k[9] * r4
    yd = y * cdist * icdist2 + k[2] * a3 + k[3] * a1 + k[10] * r2 + k[11] * r4
    return xd, yd


def radial_validity_limit(dist, r_max: float = 10.0) -> float:
    """Largest undistorted radius up to which the radial distortion stays monotonic.

    Beyond it the polynomial folds back, and OpenCV would project a far-off point into the
    image; renderers clip geometry to inside this radius.
    """
    k = np.zeros(8)
    dist = np.asarray(dist, dtype=float).ravel()
    k[: min(dist.size, 8)] = dist[:8]
    r = np.linspace(0.0, r_max, 20001)
    r2 = r * r
    radial = r * (1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3) / (1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3)
    bad = np.nonzero(np.diff(radial) <= 0)[0]
    return float(r[bad[0]]) if bad.size else float(r_max)


# --- the Blender camera that projects like a calibrated pinhole ------------------------------


@dataclass(frozen=True)
class BlenderCameraParameters:
    """Settings of a Blender camera + scene that reproduce an OpenCV pinhole K."""

    resolution_x: int
    resolution_y: int
    pixel_aspect_x: float
    pixel_aspect_y: float
    sensor_fit: str
    sensor_width: float
    sensor_height: float
    lens: float
    shift_x: float
    shift_y: float


def blender_camera_parameters(K, size) -> BlenderCameraParameters:
    """Blender lens, sensor, shift and pixel aspect reproducing the pinhole ``K`` at ``size``.

    Blender's view plane (BKE_camera_params_compute_viewplane): with ycor = aspect_y /
    aspect_x, horizontal fit has viewfac = W, vertical fit viewfac = ycor·H, and
    fx = lens·viewfac / sensor (/ ycor in y); the principal point in Blender's pixel-edge
    coordinates is (W/2 - shift_x·viewfac, H/2 + shift_y·viewfac/ycor) measured with y up.
    OpenCV puts pixel centres on integers, hence the half-pixel terms.
    """
    K = np.asarray(K, dtype=float)
    width, height = (int(v) for v in size)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # Blender wants both aspects >= 1; fx/fy = aspect_y/aspect_x.
    if fx >= fy:
        aspect_x, aspect_y = 1.0, fx / fy
    else:
        aspect_x, aspect_y = fy / fx, 1.0
    ycor = aspect_y / aspect_x
    if aspect_x * width >= aspect_y * height:
        fit, viewfac = "HORIZONTAL", float(width)
    else:
        fit, viewfac = "VERTICAL", ycor * height
    lens = fx * BLENDER_SENSOR_MM / viewfac
    shift_x = (width / 2.0 - (cx + 0.5)) / viewfac
    shift_y = ((cy + 0.5) - height / 2.0) * ycor / viewfac
    # The unused sensor dimension keeps the image's aspect so Blender's UI frame looks right.
    if fit == "HORIZONTAL":
        sensor_w, sensor_h = BLENDER_SENSOR_MM, BLENDER_SENSOR_MM * height * ycor / width
    else:
        sensor_w, sensor_h = BLENDER_SENSOR_MM * width / (height * ycor), BLENDER_SENSOR_MM
    return BlenderCameraParameters(width, height, aspect_x, aspect_y, fit, sensor_w, sensor_h, lens, shift_x, shift_y)


def intrinsics_from_blender(params: BlenderCameraParameters) -> np.ndarray:
    """The pinhole K that a Blender camera with ``params`` projects with (inverse of above)."""
    width, height = params.resolution_x, params.resolution_y
    ycor = params.pixel_aspect_y / params.pixel_aspect_x
    fit = params.sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if params.pixel_aspect_x * width >= params.pixel_aspect_y * height else "VERTICAL"
    if fit == "HORIZONTAL":
        viewfac, sensor = float(width), params.sensor_width
    else:
        viewfac = ycor * height
        sensor = params.sensor_height if fit == "VERTICAL" else params.sensor_width
    fx = params.lens * viewfac / sensor
    fy = fx / ycor
    cx = width / 2.0 - params.shift_x * viewfac - 0.5
    cy = height / 2.0 + params.shift_y * viewfac / ycor - 0.5
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def blender_matrix_world(R, t) -> np.ndarray:
    """4×4 matrix_world of the Blender camera: [Rᵀ | -Rᵀt] · diag(1, -1, -1, 1)."""
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float).ravel()
    m = np.eye(4)
    m[:3, :3] = R.T @ _CV_TO_BLENDER_CAMERA
    m[:3, 3] = -R.T @ t
    return m


def extrinsics_from_blender(matrix_world) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of the OpenCV camera whose Blender camera has ``matrix_world``.

    The rotation block is re-orthonormalised, so a camera object with scale is read as
    the unscaled camera (Blender ignores the scale for projection too).
    """
    m = np.asarray(matrix_world, dtype=float)
    rot = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0, keepdims=True)
    u, _, vt = np.linalg.svd(rot @ _CV_TO_BLENDER_CAMERA)
    r_t = u @ vt
    if np.linalg.det(r_t) < 0:
        raise PipelineError("camera matrix_world is mirrored (negative scale)")
    R = r_t.T
    t = -R @ m[:3, 3]
    return R, t
