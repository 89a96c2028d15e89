"""``actor fit``: an actor reshaped to the performer of a captured take.

A user records a short take of the performer standing in a T-pose, captures it with a model
of whatever actor they have (a bundled body, a scan of someone else), and fits that actor's
part lengths and thicknesses to the take's masks (:class:`BodyShapeFit`, the factors of
:class:`~pipeline.actor.proportions.BodyShape`). The new actor folder is then rendered and
trained like any other, and the real takes are captured with it.

The shape is fitted to outlines, both ways: each surface point that makes the posed
actor's outline in a view (found by rendering it) should lie on the observed outline, and
each observed outline pixel should have such a point near it. The refinement's own
objective (every point inside the silhouette, every contour pixel near some point) suits a
pose but not a shape: points inside a too-big body cost nothing, so it favours a body
bigger than the performer's.

The take folder says everything the fit needs: ``capture.amc`` on ``actor.asf``, the masks
at the working size in ``masks/<camera>/``, and in ``quality.json`` each camera's working
size and the part of its image that had real pixels (footage placed by registration leaves
a border that no camera saw, which counts as neither silhouette nor background).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from ..actor import FACTOR_RANGE, BodyShape, load_actor, posed_shape_basis, reshaped_actor, write_actor
from ..cameras import load_calibration, save_calibration
from ..core import VERB_ACTOR_FIT, FileFormatError, PipelineError, asf_to_world, check_output_dir, output_directory
from ..motion import TRANSLATION_DOFS, Motion, read_amc, read_asf
from ..render import RasterRenderer
from .refine_frame import SilhouetteRefiner, projection_jacobian, saturate, silhouette_edge, silhouette_unit
from .root_tracking import world_to_asf_root
from .silhouette_check import judge_capture
from .take_footage import mask_path, take_footage

CALIBRATION_FILE = "calibration.toml"  # the rig's calibration as corrected on the take
DEFAULT_FRAMES = 8
DEFAULT_PASSES = 2
SHAPE_SIGMA = 1.0  # the prior's width on each factor: a part the views barely see stays near 1
MAX_SHIFT_M = 0.3
OUTLINE_POINTS = 6000  # surface points whose projections may make an outline
OUTLINE_SAMPLES = 400  # observed outline pixels per view
OUTLINE_TURNS = 3  # outline found again, then least squares, per shape step
# in 1 % of the silhouette's height: an outline pixel farther from any point (a segmentation
# blob, a limb posed elsewhere) stops pulling the body's proportions
OUTLINE_SATURATION = 10.0
# the priors' widths on a camera's correction (a turn, rad, and a move, m, in its own frame):
# two calibrations of one rig differ by about this much, and at the working scale a turn of
# 0.01 rad moves the image by some 4 pixels
CAMERA_TURN_SIGMA = 0.01
CAMERA_MOVE_SIGMA = 0.05
MAX_CAMERA_TURN = 0.05
MAX_CAMERA_MOVE = 0.2
CAMERA_SIGMA = np.r_[np.full(3, CAMERA_TURN_SIGMA), np.full(3, CAMERA_MOVE_SIGMA)]
CAMERA_BOUND = np.r_[np.full(3, MAX_CAMERA_TURN), np.full(3, MAX_CAMERA_MOVE)]
CAMERA_STEP = np.r_[np.full(3, 0.003), np.full(3, 0.01)]  # the solver's scale of a correction


def corrected_camera(camera, correction):
    """``camera`` turned by ``correction[:3]`` (a rotation vector, rad) and moved by
    ``correction[3:]`` (m), both in its own frame: a point it saw at x it sees at R x + d."""
    turn = cv2.Rodrigues(np.asarray(correction[:3], float).reshape(3, 1))[0]
    return camera.replace(R=turn @ camera.R, t=turn @ camera.t + np.asarray(correction[3:], float))


def camera_correction(before, after) -> np.ndarray:
    """The correction (rotation vector, rad; move, m) that :func:`corrected_camera` applies to
    ``before`` to give ``after``."""
    turn = after.R @ before.R.T
    return np.r_[cv2.Rodrigues(turn)[0].ravel(), after.t - turn @ before.t]


def _valid_box(entry: dict, size) -> tuple[int, int, int, int] | None:
    """The window (x0, y0, x1, y1) of the working image that had real pixels, or None."""
    box = entry.get("valid_region")
    if not box:
        return None
    x0, y0, x1, y1 = (int(v) for v in box)
    return max(0, x0), max(0, y0), min(size[0], x1), min(size[1], y1)


class BodyShapeFit:
    """Fits an actor's part lengths and thicknesses (:class:`~pipeline.actor.proportions.
    BodyShape`) and the take's poses to segmented silhouettes, in turns.

    Each pass refines every frame's pose on the actor as reshaped so far
    (:class:`~pipeline.capture.refine_frame.SilhouetteRefiner`), then moves every factor
    and one shift of the whole take at once, the joint angles held (:meth:`_shape_step`:
    the posed actor's outline against the observed one, both ways). A pose fitted to the
    wrong body bends to make up for it, and a body fitted to a wrong pose swells to cover
    it; turns let each correct the other. ``passes=0``: the shape alone, on the poses given.

    ``cameras=True`` also corrects each camera's pose a little in the shape step (a turn
    and a move in its own frame, each with a prior: :data:`CAMERA_TURN_SIGMA`,
    :data:`CAMERA_MOVE_SIGMA`): at the working scale a calibration a pixel or two off in one
    view costs as much as a wrong body, and the shape would bend to make up for it.

    ``fit(actor, motion, cameras, masks)``: ``motion`` on the actor's skeleton, one row per
    entry of ``masks[f][c]`` (camera ``c``'s mask at that camera's size, or None).
    Fitted: ``shape_``, ``shift_`` (m, world, in the returned motion's roots already),
    ``motion_`` (the refined poses), ``cameras_`` (the cameras as corrected, or as given),
    ``cost_`` (each least-squares solve of the shape: its cost before and after).
    """

    def __init__(self, passes: int = DEFAULT_PASSES, sigma: float = SHAPE_SIGMA, refiner=None, cameras=False):
        self.passes = passes
        self.sigma = sigma
        self.refiner = refiner
        self.cameras = cameras

    def fit(self, actor, motion, cameras, masks, progress=None):
        """``progress(message)``, if given, hears of each pass."""
        refiner = self.refiner if self.refiner is not None else SilhouetteRefiner(part_candidates=0)
        shape = BodyShape()
        self.cost_ = []
        self.shift_ = np.zeros(3)
        cameras = list(cameras)
        per_camera = [[row[c] for row in masks] for c in range(len(cameras))]
        passes = max(self.passes, 1)
        for number in range(1, passes + 1):
            if self.passes:
                refiner.fit(reshaped_actor(actor, shape))
                motion, _ = refiner.refine_motion(motion, cameras, per_camera)
            shape, shift, cameras = self._shape_step(actor, motion, cameras, masks, shape)
            motion = _shifted(motion, actor.skeleton, shift)
            self.shift_ = self.shift_ + shift
            if progress is not None:
                progress(f"pass {number}/{passes}: outline cost {self.cost_[-1][1]:.2f}")
        self.shape_ = shape
        self.motion_ = motion
        self.cameras_ = cameras
        return self

    def _shape_step(self, actor, motion, cameras, masks, shape):
        """The factors, the take's shift (and the cameras' corrections) that fit the
        silhouettes' outlines best, the poses held: a few turns of finding which surface
        points make the posed actor's outline in each view (rendered), then least squares on
        their distance to the observed outline and the observed outline's distance to them
        (both ways, so neither a bigger nor a smaller body is favoured)."""
        rows = np.arange(0, len(actor.rest_vertices), max(1, len(actor.rest_vertices) // OUTLINE_POINTS))
        x0 = shape.vector()
        n = len(x0)
        n_cams = len(cameras) if self.cameras else 0
        n_views = sum(m is not None for row in masks for m in row)
        lo, hi = FACTOR_RANGE
        prior = np.sqrt(n_views) / self.sigma
        # each camera's correction is held to its prior as firmly as the shape is, per view
        views_of = [max(1, sum(row[c] is not None for row in masks)) for c in range(n_cams)]
        camera_prior = np.repeat(np.sqrt(views_of), 6) / np.tile(CAMERA_SIGMA, n_cams)
        camera_bound = np.tile(CAMERA_BOUND, n_cams)
        base, basis = posed_shape_basis(actor, motion, shape, rows)
        observed = [[_Outline(m) if m is not None else None for m in row] for row in masks]
        observed = [[o if o is not None and not o.empty else None for o in row] for row in observed]
        z = np.zeros(n + 3 + 6 * n_cams)
        z[:n] = x0

        def cameras_at(zz):
            if not n_cams:
                return cameras
            return [corrected_camera(cam, zz[n + 3 + 6 * c : n + 9 + 6 * c]) for c, cam in enumerate(cameras)]

        for _ in range(OUTLINE_TURNS):
            reshaped = reshaped_actor(actor, BodyShape.from_vector(z[:n]))
            shifted = _shifted(motion, actor.skeleton, z[n : n + 3])
            turn_cameras = cameras_at(z)
            renderer = RasterRenderer(turn_cameras)
            rims = []
            for f, vertices in enumerate(asf_to_world(reshaped.pose_vertices(shifted))):
                rendered = renderer.render(vertices, actor.faces)
                points = vertices[rows]
                rims.append(
                    [
                        None if o is None else o.rim_of(cam, points, r)
                        for o, cam, r in zip(observed[f], turn_cameras, rendered)
                    ]
                )

            def residuals(zz, rims=rims):
                res, jac = [], []
                views = cameras_at(zz)
                for f, row in enumerate(observed):
                    points = base[f] + np.tensordot(zz[:n] - x0, basis[:, f], axes=1) + zz[n : n + 3]
                    derivatives = np.concatenate([basis[:, f], np.broadcast_to(np.eye(3)[:, None], (3, *points.shape))])
                    for c, (view, rim) in enumerate(zip(row, rims[f])):
                        if view is None or rim is None or not len(rim):
                            continue
                        d = derivatives[:, rim]
                        if n_cams:
                            d = np.concatenate([d, _camera_derivatives(views[c], points[rim])])
                        r, j = view.residuals(views[c], points[rim], d)
                        if n_cams:
                            # this view's correction columns, where its camera's are
                            full = np.zeros((len(r), len(zz)))
                            full[:, : n + 3] = j[:, : n + 3]
                            full[:, n + 3 + 6 * c : n + 9 + 6 * c] = j[:, n + 3 :]
                            j = full
                        res.append(r)
                        jac.append(j)
                res.append(prior * (zz[:n] - 1.0))
                jac.append(np.hstack([prior * np.eye(n), np.zeros((n, len(zz) - n))]))
                if n_cams:
                    res.append(camera_prior * zz[n + 3 :])
                    jac.append(np.hstack([np.zeros((6 * n_cams, n + 3)), np.diag(camera_prior)]))
                return np.concatenate(res), np.vstack(jac)

            last = {}

            def evaluated(zz, residuals=residuals, last=last):
                # the solver asks for the residuals and the Jacobian at the same point in turn
                if last.get("z") is None or not np.array_equal(last["z"], zz):
                    last["z"], last["value"] = np.array(zz), residuals(zz)
                return last["value"]

            before = 0.5 * float(np.sum(evaluated(z)[0] ** 2))
            result = least_squares(
                lambda zz, evaluated=evaluated: evaluated(zz)[0],
                z,
                jac=lambda zz, evaluated=evaluated: evaluated(zz)[1],
                bounds=(
                    np.r_[np.full(n, lo), np.full(3, -MAX_SHIFT_M), -camera_bound],
                    np.r_[np.full(n, hi), np.full(3, MAX_SHIFT_M), camera_bound],
                ),
                max_nfev=15,
                x_scale=np.r_[np.full(n, 0.05), np.full(3, 0.02), np.tile(CAMERA_STEP, n_cams)],
            )
            self.cost_.append((before, float(result.cost)))
            z = result.x
        return BodyShape.from_vector(z[:n]), z[n : n + 3], cameras_at(z)


def _camera_derivatives(camera, points) -> np.ndarray:
    """(6, P, 3): for each parameter of :func:`corrected_camera`'s correction, the world
    displacement of ``points`` that moves their image as that parameter does."""
    in_camera = points @ camera.R.T + camera.t
    axes = np.eye(3)
    turn = np.stack([np.cross(axes[k], in_camera) for k in range(3)])
    move = np.broadcast_to(axes[:, None, :], (3, *points.shape))
    return np.concatenate([turn, move]) @ camera.R


class _Outline:
    """One view's observed silhouette outline: the distance to it everywhere (with its
    gradient) and its pixels, in units of 1 % of the silhouette's height."""

    def __init__(self, mask):
        mask = np.asarray(mask) > 0
        self.empty = not mask.any()
        if self.empty:
            return
        self.unit = silhouette_unit(mask)
        # the image border cuts a silhouette without making an outline there
        edge = silhouette_edge(mask)
        ys, xs = np.nonzero(edge)
        self.contour = np.stack([xs, ys], axis=1).astype(float)[:: max(1, len(xs) // OUTLINE_SAMPLES)]
        dt = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 5).astype(np.float32) / self.unit
        gy, gx = np.gradient(dt)
        self.field = np.dstack([dt, gx, gy]).astype(np.float32)

    def rim_of(self, camera, points, rendered) -> np.ndarray:
        """Indices of ``points`` (world) that ``camera`` projects onto the outline of
        ``rendered``."""
        if not np.any(rendered):
            return np.zeros(0, int)
        near = cv2.dilate(silhouette_edge(rendered > 0).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        px = np.round(camera.project(points)).astype(int)
        h, w = near.shape
        seen = (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)
        hit = np.zeros(len(points), bool)
        hit[seen] = near[px[seen, 1], px[seen, 0]]
        return np.flatnonzero(hit)

    def residuals(self, camera, points, derivatives):
        """Residuals and Jacobian (R, n) of rim ``points`` (P, 3) seen by ``camera``, whose
        derivatives are (n, P, 3): each point's distance to the observed outline, and each
        observed outline pixel's distance to the nearest point, both saturated."""
        pix = camera.project(points)
        dproj = projection_jacobian(camera, points, pix)
        h, w = self.field.shape[:2]
        look = cv2.remap(
            self.field, pix[:, None, :].astype(np.float32), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )[:, 0]
        seen = (pix[:, 0] >= 0) & (pix[:, 0] <= w - 1) & (pix[:, 1] >= 0) & (pix[:, 1] <= h - 1)
        value, slope = saturate(look[:, 0].astype(float) * seen, OUTLINE_SATURATION)
        weight = 1.0 / np.sqrt(len(points))
        grad = look[:, 1:].astype(float) * (seen * slope * weight)[:, None]
        rows = [weight * value]
        jacs = [np.einsum("pa,pak,npk->pn", grad, dproj, derivatives)]
        distance, nearest = cKDTree(pix).query(self.contour, k=1)
        direction = (pix[nearest] - self.contour) / np.maximum(distance, 1e-9)[:, None]
        value, slope = saturate(distance / self.unit, OUTLINE_SATURATION)
        weight = 1.0 / np.sqrt(len(self.contour))
        rows.append(weight * value)
        step = direction * (weight * slope / self.unit)[:, None]
        jacs.append(np.einsum("pa,pak,npk->pn", step, dproj[nearest], derivatives[:, nearest]))
        return np.concatenate(rows), np.vstack(jacs)


def _shifted(motion, skeleton, shift):
    """``motion`` with its root moved by ``shift`` (m, world)."""
    dofs = skeleton.channel_layout()["root"]
    delta = world_to_asf_root(shift, skeleton.scale)
    channels = {k: v.copy() for k, v in motion.channels.items()}
    for i, d in enumerate(dofs):
        if d in TRANSLATION_DOFS:
            channels["root"][:, i] += delta[TRANSLATION_DOFS.index(d)]
    return Motion(motion.frame_ids.copy(), channels, motion.source)


def _pooled_iou(actor, motion, cameras, masks) -> tuple[float, dict]:
    """IoU of ``actor`` posed by ``motion`` (on its skeleton) against ``masks[f][c]``, pooled
    over the frames and cameras, and per camera (:func:`judge_capture`)."""
    row_of = {int(f): i for i, f in enumerate(motion.frame_ids)}
    column_of = {cam.name: c for c, cam in enumerate(cameras)}
    agreement = judge_capture(
        actor, actor.skeleton, motion, cameras, lambda frame, name: masks[row_of[frame]][column_of[name]]
    )
    summary = agreement.summary()
    per_camera = {n: round(v, 4) for n, v in summary.items() if n != "overall" and v is not None}
    return summary["overall"] or 0.0, per_camera


def fit_actor_to_take(
    actor_dir,
    take_dir,
    calibration,
    out_dir,
    frames: int = DEFAULT_FRAMES,
    passes: int = DEFAULT_PASSES,
    overwrite=False,
    blend=True,
    refine_cameras=False,
    progress=print,
) -> dict:
    """Write OUT_DIR: the actor of ``actor_dir`` with the part lengths and thicknesses that
    best explain the masks of the take in ``take_dir`` (captured in ``calibration``'s
    cameras), fitted on up to ``frames`` frames spread over the take in ``passes`` passes
    with their poses (:class:`BodyShapeFit`). Returns the fit's record (also in
    OUT_DIR/fit_report.json under ``proportions``) and the ``seconds`` it took.

    ``refine_cameras``: the cameras' poses are corrected with the shape, and the whole
    calibration, so corrected, is written as OUT_DIR/:data:`CALIBRATION_FILE` (Pose2Sim
    TOML; a camera the take has no masks of is written as it was)."""
    started = time.monotonic()
    check_output_dir(out_dir, VERB_ACTOR_FIT, overwrite)
    take_dir = Path(take_dir)
    actor = load_actor(actor_dir)
    sources = take_footage(take_dir)
    if not sources.masks:
        raise PipelineError(f"{take_dir}: no masks/ folder with segmented frames; choose a take that capture wrote")
    for name in ("actor.asf", "capture.amc"):
        if not (take_dir / name).is_file():
            raise PipelineError(f"{take_dir}: no {name}; choose a take that capture wrote")
    skeleton = read_asf(take_dir / "actor.asf")
    motion = read_amc(take_dir / "capture.amc", skeleton)
    footage = json.loads((take_dir / "quality.json").read_text(encoding="utf-8")).get("footage", {}).get("cameras", {})
    calibrated = {c.name: c for c in load_calibration(calibration)}
    names = [n for n in sources.masks if n in calibrated]
    missing = sorted(set(sources.masks) - set(calibrated))
    if missing:
        raise PipelineError(
            f"{calibration}: no camera named {', '.join(missing)}, which the take {take_dir} has masks of"
        )
    if frames < 1:
        raise PipelineError(f"--frames must be at least 1, got {frames}")

    picked = np.unique(np.linspace(0, motion.n_frames - 1, min(frames, motion.n_frames)).round().astype(int))
    masks, cameras, known = [], None, []
    for row in picked:
        frame = int(motion.frame_ids[row])
        views = []
        for name in names:
            path = mask_path(take_dir / "masks", name, frame)
            image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
            if path.is_file() and image is None:
                raise FileFormatError(path, "cannot be read as an image")
            views.append(image)
        masks.append(views)
    sizes = []
    for c, name in enumerate(names):
        shapes = {m[c].shape for m in masks if m[c] is not None}
        if len(shapes) > 1:
            raise FileFormatError(sources.masks[name].path.parent, f"masks of different sizes {sorted(shapes)}")
        if not shapes:
            raise PipelineError(f"{take_dir}: camera {name!r} has no mask in the frames picked for the fit")
        h, w = shapes.pop()
        sizes.append((w, h))
        known.append(_valid_box(footage.get(name, {}), (w, h)))
    cameras = []
    for c, (name, size) in enumerate(zip(names, sizes)):
        # beyond the pixels a camera saw is unknown: crop both to them, as capture does
        camera, box = calibrated[name].resized(size), known[c]
        if box is not None and tuple(box) != (0, 0, *size):
            camera = camera.cropped(box)
            for row in masks:
                if row[c] is not None:
                    row[c] = row[c][box[1] : box[3], box[0] : box[2]]
        cameras.append(camera)
    progress(
        f"fitting the part lengths and thicknesses of {Path(actor_dir).name} to {len(picked)} frames of "
        f"{take_dir.name} in {len(cameras)} cameras ({', '.join(names)}), {passes} passes"
    )
    motion = actor.motion_for(motion.select(picked), skeleton)
    iou_before, per_camera_before = _pooled_iou(actor, motion, cameras, masks)
    fit = BodyShapeFit(passes=passes, cameras=refine_cameras).fit(actor, motion, cameras, masks, progress=progress)
    fitted = reshaped_actor(actor, fit.shape_)
    iou_after, per_camera_after = _pooled_iou(fitted, fit.motion_, fit.cameras_, masks)
    record = {
        "take": str(take_dir),
        "frames": [int(f) for f in motion.frame_ids],
        "cameras": names,
        "passes": passes,
        **fit.shape_.to_dict(),
        "root_shift_m": [round(float(v), 4) for v in fit.shift_],
        "iou_before": round(iou_before, 4),
        "iou": round(iou_after, 4),
        "iou_per_camera_before": per_camera_before,
        "iou_per_camera": per_camera_after,
        "cost_per_solve": [[round(a, 3), round(b, 3)] for a, b in fit.cost_],
    }
    if refine_cameras:
        corrections = {name: camera_correction(a, b) for name, a, b in zip(names, cameras, fit.cameras_)}
        record["calibration"] = CALIBRATION_FILE
        record["camera_corrections"] = {
            name: {
                "turn_deg": round(float(np.degrees(np.linalg.norm(c[:3]))), 3),
                "move_mm": round(float(1000 * np.linalg.norm(c[3:])), 1),
                "rotation_vector": [round(float(v), 6) for v in c[:3]],
                "move_m": [round(float(v), 5) for v in c[3:]],
            }
            for name, c in corrections.items()
        }
    progress(
        "lengths "
        + ", ".join(f"{k} {v:.3f}" for k, v in record["length"].items())
        + "; thickness "
        + ", ".join(f"{k} {v:.3f}" for k, v in record["thickness"].items())
        + f"; pooled IoU, the take's poses refined on it: {iou_before:.3f} -> {iou_after:.3f}"
    )
    report = dict(actor.report)
    report.pop("blend", None)
    report["proportions"] = record | {"from_actor": str(actor_dir)}
    with np.load(Path(actor_dir) / "weights.npz", allow_pickle=False) as data:
        method = str(data["method"]) if "method" in data else "heat"
    with output_directory(out_dir, VERB_ACTOR_FIT, overwrite) as tmp:
        comments = [f"{actor_dir} reshaped to the performer of {take_dir}"]
        write_actor(tmp, fitted, method, report, comments, blend, progress=progress, started=started)
        if refine_cameras:
            rig = [
                corrected_camera(c, corrections[c.name]) if c.name in corrections else c for c in calibrated.values()
            ]
            save_calibration(Path(tmp) / CALIBRATION_FILE, rig, "toml")
            moved = ", ".join(
                f"{n} {v['turn_deg']:.2f} deg {v['move_mm']:.0f} mm" for n, v in record["camera_corrections"].items()
            )
            progress(f"cameras corrected: {moved} -> {Path(out_dir) / CALIBRATION_FILE}")
    return record | {"seconds": report["seconds"]}
