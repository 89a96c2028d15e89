"""Analysis-by-synthesis refinement of an estimated pose against the observed silhouettes.

Neighbour retrieval can only return (combinations of) training poses; this module moves a
pose off that set: the actor is posed, its surface points are projected into every
calibrated camera and the pose is changed until the model fits the silhouettes.

The objective of one frame, in units of 1 % of each view's silhouette height (so it does
not depend on the image resolution):

* **inside**: every surface point of the body projects inside every silhouette (true of
  all points, visible or occluded), so each projected point costs the observed mask's
  outside distance transform there (bilinear, 0 inside the silhouette); a point beyond the
  image border costs nothing, since the camera cannot say where it should be;
* **coverage**: every observed silhouette contour pixel should have a projected model point
  near it (the distance to the nearest one), which pulls limbs out to where the footage
  shows them; where the image border cuts the silhouette there is no contour;
* **prior**: the channel values stay close to the starting pose's (σ in degrees / metres;
  for a ball joint, the angle it turned from the start).

Parameters are the AMC channels of the major bones (the rotation DOFs the ASF gives them,
bounded by its limits widened by ``limit_margin_deg``, angles wrapped) plus root orientation
and translation. The root and ball joints whose Euler angles can lock (hips, shoulders)
are instead solved as rotation vectors about their starting rotation, unbounded
(``ball_joints``).
They are optimised with ``scipy.optimize.least_squares`` and a chain-rule
Jacobian (see :meth:`SilhouetteRefiner._data_terms`). Several starting poses (the
estimator's, the neighbouring frame's answer when tracking, e.g. its nearest training
poses) may be refined; the lowest-cost result wins. Before solving, the estimate's limbs
are searched over configurations of the training poses and its body over turns about the
root (:meth:`SilhouetteRefiner._search_limbs`, :meth:`SilhouetteRefiner._search_orientation`):
the local solve cannot leave a limb on the wrong side or a body facing the wrong way (the
orientation search is opt-in). Every start but the estimate is first placed where the root
tracker puts its own pose in the silhouettes (``place_starts``): the root was placed for
the estimate's pose, and a body upside down hangs on the other side of the pelvis.
:func:`refine_sequence` tracks through a take in alternating passes. In the first, a second
track follows the body facing the other way (turned 180° about the vertical, the classic
silhouette ambiguity) and takes over a run of frames it fits clearly better
(:class:`_OtherHeading`). A spinning root is carried on at its last rate as one more start,
and a frame that fits much worse than the one before, or than the pass's frames so far
typically do, is solved again from the last answer turned over a little about each of the
body's axes (``tumble_deg``, a flip).
"""

from __future__ import annotations

import itertools
import time

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.optimize import least_squares
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from ..actor import LinearBlendSkin
from ..core import ASF_TO_WORLD, PipelineError, euler_to_matrix, matrix_to_euler, one_blas_thread
from ..motion import (
    MAJOR_BONES,
    ROTATION_DOFS,
    TRANSLATION_DOFS,
    TRUNK,
    Motion,
    Skeleton,
    axis_matrix,
    body_parts,
    forward_kinematics,
    retarget,
)
from .damped_least_squares import BoundedLM
from .posed_skin import PosedSkin
from .root_tracking import RootTracker, world_to_asf_root


def silhouette_unit(mask) -> float:
    """1 % of the height of a silhouette (a boolean mask with at least one pixel), in
    pixels: distances in these units do not depend on the image's resolution."""
    rows = np.nonzero(np.asarray(mask).any(axis=1))[0]
    return max((rows[-1] - rows[0] + 1) / 100.0, 1e-6)


def silhouette_edge(mask) -> np.ndarray:
    """The outline pixels of a boolean silhouette: beyond the image border is unknown, not
    background, so where the border cuts the silhouette there is no outline."""
    mask = np.asarray(mask, dtype=bool)
    return mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=1).astype(bool)


def projection_jacobian(camera, points, pixels, eps: float = 1e-5) -> np.ndarray:
    """(P, 2, 3) derivatives of ``camera``'s projection of world ``points`` (P, 3), whose
    projections are ``pixels``, by one-sided differences per axis."""
    return np.stack([(camera.project(points + eps * np.eye(3)[k]) - pixels) / eps for k in range(3)], axis=2)


class _View:
    """One camera's observed silhouette prepared for the objective."""

    def __init__(self, camera, mask, n_contour: int):
        mask = np.asarray(mask) > 0
        if mask.shape != (camera.height, camera.width):
            raise PipelineError(
                f"camera {camera.name}: mask {mask.shape[::-1]} does not match "
                f"the camera's image size {camera.width}x{camera.height}"
            )
        self.camera = camera
        self.empty = not mask.any()
        if self.empty:
            return
        self.unit = silhouette_unit(mask)
        outside = (~mask).astype(np.uint8)
        self.dt = cv2.distanceTransform(outside, cv2.DIST_L2, 5).astype(float) / self.unit
        # beyond the image border is unknown, not background: a silhouette cut by the border
        # has no contour there, so the coverage term does not pull limbs to the border
        ys, xs = np.nonzero(silhouette_edge(mask))
        step = max(1, len(xs) // max(n_contour, 1))
        self.contour = np.stack([xs[::step], ys[::step]], axis=1).astype(float)

        gy, gx = np.gradient(self.dt)
        self.grad = (gx, gy)
        self._field = None

    def inside_field(self, pixels):
        """:meth:`inside` in one bilinear look-up of the distance and its gradient (float32),
        and the mask of the pixels the camera sees."""
        if self._field is None:
            self._field = np.dstack([self.dt, *self.grad]).astype(np.float32)
        h, w = self.dt.shape
        x, y = pixels[:, 0], pixels[:, 1]
        seen = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
        n = len(pixels)
        rows = -(-n // _REMAP_WIDTH)  # OpenCV's maps must stay under 32,767 rows and columns
        xy = np.zeros((rows * _REMAP_WIDTH, 2), np.float32)
        xy[:n] = pixels
        look = cv2.remap(
            self._field, xy.reshape(rows, _REMAP_WIDTH, 2), None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        ).reshape(-1, 3)[:n]
        look[~seen] = 0.0
        return look[:, 0].astype(float), look[:, 1:].astype(float)

    def inside(self, pixels, gradient: bool = True):
        """Outside distance (units) at each pixel (P, 2) and its gradient (P, 2), bilinear.
        A point that projects beyond the image costs nothing: the camera does not see there,
        so a limb out of view is not pulled back into the frame. ``gradient=False``: the
        distance alone."""
        x, y = pixels[:, 0], pixels[:, 1]
        h, w = self.dt.shape
        seen = (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
        coords = [np.clip(y, 0, h - 1), np.clip(x, 0, w - 1)]
        value = np.where(seen, map_coordinates(self.dt, coords, order=1, mode="nearest"), 0.0)
        if not gradient:
            return value
        grad = np.stack([map_coordinates(g, coords, order=1, mode="nearest") for g in self.grad], axis=1)
        grad[~seen] = 0.0
        return value, grad

    def coverage(self, pixels):
        """Distance (units) from each contour pixel to the nearest projected point, the
        index of that point and the unit direction from the contour pixel to it."""
        dist, idx = _nearest(pixels, self.contour)
        diff = pixels[idx] - self.contour
        norm = np.maximum(np.linalg.norm(diff, axis=1), 1e-9)
        return dist / self.unit, idx, diff / norm[:, None]


class SilhouetteRefiner:
    """Refine single-frame poses of ``actor`` so its silhouettes match observed masks.

    Measured effects of these settings are in docs/experiments/refinement.md.

    Parameters
    ----------
    bones : bones whose rotation DOFs are optimised; root orientation and translation are
        always optimised too. Default: the 18 major bones (``MAJOR_BONES``).
    n_points : surface points of the actor used (evenly subsampled vertices). Default 1500.
    n_contour : observed contour pixels per view for the coverage term. Default 200.
    rotation_sigma_deg, translation_sigma : the prior's width per channel, in degrees and
        metres. Defaults 30° and 0.1 m.
    coverage_weight : weight of the coverage term relative to the inside term. Default 1.
    max_nfev : iterations of ``least_squares`` per starting pose. Default 15.
    step_deg : the step, in degrees, of the one-sided differences that give the Jacobian
        of the surface points with respect to each angle (translations step 5 mm).
        Default 0.5°.
    saturation : if > 0, each distance d (in units of 1 % of the silhouette height)
        counts as saturation·tanh(d / saturation), so far-off pixels (segmentation errors)
        stop pulling. Default 10.
    limit_margin_deg : the ASF limits are widened by this much on both sides, because
        performers leave the template's limits; much wider margins let poorly seen bones
        (clavicles, feet, a hinge bending backwards) run off. Default 20°.
    spine_twist_margin_deg : the margin instead for the spine's twist, the turn of each
        segment between the root and a limb about its own bone (CMU: lowerback, upperback
        and thorax about their vertical). Silhouettes barely see it, and it adds up along
        the spine: with the general margin three segments reach ±150°, enough to face the
        upper body backwards over legs that face forwards, a pose that fits silhouettes
        about as well. The template's ±30° each already allow ±90°. Default 0°.
    part_candidates : limb configurations (farthest-point samples of the ``poses`` given to
        :meth:`fit`, e.g. the training poses) tried for each limb of the estimate before the
        local solve, keeping whichever lowers the data cost: a limb that retrieval put on
        the wrong side is a local minimum the solver cannot climb out of. 0 turns it off.
        Default 200.
    search_previous : search the limbs of ``previous`` (the neighbouring frame's answer,
        when tracking) over the candidates too, as the estimate's are. A limb the track
        carried into a wrong basin stays there otherwise, frame after frame, whenever the
        estimate fits worse elsewhere: on held-out footage this took the capture from the
        true masks from 14.3° to 8.4° and from 20.8° to 5.6°. Default True.
    search_orientation : also try the estimate's body turned about its root by 47
        rotations and solve the best as another start. It turns back a body that faces the
        wrong way, but on real takes a turned body often fits a wrong actor's silhouettes
        better than the right orientation does. Default False.
    hold_spread_deg : a rotation channel (other than the root's) that all the ``poses``
        given to :meth:`fit` hold within this spread is not optimised but set to their
        value: the silhouettes barely see such channels (CMU's clavicles read 0 in every
        frame), and the solve would bend them to make up for a body-shape mismatch. 0 turns
        it off; so does fitting without poses or with fewer than 10. Default 0.5°.
    ball_joints : a segment whose three rotation channels are all solved and whose middle
        angle may reach within 15° of ±90° (the root; CMU's hips and shoulders, not its
        spine) is solved as a rotation vector about each start's rotation, unbounded, with
        the prior on the angle turned: there its Euler angles lock, and a box of Euler
        limits cannot describe where the joint goes. False: every joint as bounded
        channels. Default True.
    heading_window, heading_ratio : when tracking in a search pass
        (:func:`pipeline.capture.refine_take.refine_rotations`), a second track follows the
        body turned 180° about the vertical; when it fits each of ``heading_window``
        consecutive frames better and their summed cost is below ``heading_ratio`` times
        the first track's, it takes over those frames. A window of 0 turns it off.
        Defaults 5 and 0.8.
    tumble_deg, tumble_ratio : when tracking, a frame whose refined cost exceeds
        ``tumble_ratio`` times the frame before's (or times 1, a good real fit's cost, if
        that is more) is solved again from the frame before's answer with the body turned
        by ± each angle of ``tumble_deg`` about each of its own three axes (6 starts per
        angle), keeping whichever fits better: in a flip the body turns 30–50° between
        frames at 30 Hz, about an axis the root's extrapolated turn does not know yet.
        0 turns it off. Defaults (20°, 40°) and 2.
    tumble_typical : a tracked frame whose refined cost exceeds this many times the median
        cost of the frames tracked before it in the pass (floored at 1 as above) is tumbled
        too: a track lost over several frames rises less than twice a frame, while a take
        whose every frame fits alike, badly or well, is left alone. 0 turns it off.
        Default 2.
    tumble_cost : a tracked frame whose refined cost exceeds this is tumbled too, however
        it compares with the frames before. Default infinity (off).
    place_starts : every start but the estimate is first moved to where the root tracker
        places its own pose in the frame's silhouettes
        (:class:`pipeline.capture.root_tracking.RootTracker`), as it placed the estimate's:
        a start posed otherwise (the last answer in a flip, a training neighbour) carries
        its body elsewhere about the root. False: every start at the estimate's root.
        Default True.
    """

    def __init__(
        self,
        bones=MAJOR_BONES,
        n_points: int = 1500,
        n_contour: int = 200,
        rotation_sigma_deg: float = 30.0,
        translation_sigma: float = 0.1,
        coverage_weight: float = 1.0,
        max_nfev: int = 15,
        step_deg: float = 0.5,
        saturation: float = 10.0,
        limit_margin_deg: float = 20.0,
        spine_twist_margin_deg: float = 0.0,
        part_candidates: int = 200,
        search_previous: bool = True,
        search_orientation: bool = False,
        hold_spread_deg: float = 0.5,
        ball_joints: bool = True,
        heading_window: int = 5,
        heading_ratio: float = 0.8,
        tumble_deg=(20.0, 40.0),
        tumble_ratio: float = 2.0,
        place_starts: bool = True,
        tumble_cost: float = np.inf,
        tumble_typical: float = 2.0,
        impl: str = "fast",
    ):
        self.bones = tuple(bones)
        self.n_points = n_points
        self.n_contour = n_contour
        self.rotation_sigma_deg = rotation_sigma_deg
        self.translation_sigma = translation_sigma
        self.coverage_weight = coverage_weight
        self.max_nfev = max_nfev
        self.step_deg = step_deg
        self.saturation = saturation
        self.limit_margin_deg = limit_margin_deg
        self.spine_twist_margin_deg = spine_twist_margin_deg
        self.part_candidates = part_candidates
        self.search_previous = search_previous
        self.search_orientation = search_orientation
        self.hold_spread_deg = hold_spread_deg
        self.ball_joints = ball_joints
        self.heading_window = heading_window
        self.heading_ratio = heading_ratio
        self.tumble_deg = tumble_deg
        self.tumble_ratio = tumble_ratio
        self.place_starts = place_starts
        self.tumble_cost = tumble_cost
        self.tumble_typical = tumble_typical
        self.impl = impl

    # ------------------------------------------------------------------ setup
    def fit(self, actor, poses: Motion | None = None) -> SilhouetteRefiner:
        """Prepare the actor's subsampled skin and, given ``poses`` (a motion on the actor's
        skeleton, e.g. the training poses), each limb's candidate configurations."""
        skin = actor.skin
        step = max(1, len(skin.rest_vertices) // max(int(self.n_points), 1))
        keep = np.arange(0, len(skin.rest_vertices), step)
        self.actor_ = actor
        self.skeleton_ = actor.skeleton
        self.skin_ = LinearBlendSkin(
            skin.rest_vertices[keep],
            skin.weights[keep],
            skin.bone_names,
            skin.rest_rotations,
            skin.rest_origins,
            batch_frames=256,
        )
        self.layout_ = self._layout(actor.skeleton)
        self.held_ = {}
        if poses is not None and poses.n_frames >= _HOLD_MIN_POSES and self.hold_spread_deg > 0:
            values = self._params(poses)
            spread = np.ptp(_wrap(values - values[:1]), axis=0)
            held = [
                s != "root" and kind == "r" and spread[k] <= np.radians(self.hold_spread_deg)
                for k, (s, _, kind, _) in enumerate(self.layout_)
            ]
            self.held_ = {(s, i): float(values[0, k]) for k, (s, i, _, _) in enumerate(self.layout_) if held[k]}
            self.layout_ = [entry for entry, h in zip(self.layout_, held) if not h]
        self.balls_ = self._balls() if self.ball_joints else []
        if self.impl not in _IMPLS:
            raise PipelineError(f"refinement implementation {self.impl!r}: expected one of {', '.join(_IMPLS)}")
        self.posed_ = None
        self.known_skeleton_ = (None, False)
        self.views_ = {}
        if self.impl == "fast":
            try:
                self.posed_ = PosedSkin(actor.skeleton, self.skin_, self.layout_, self.balls_)
            except PipelineError:
                self.posed_ = None  # a skeleton the analytic model does not cover: differences
        self.parts_ = []
        if poses is not None and self.part_candidates > 0 and poses.n_frames:
            self.parts_ = self._limb_candidates(poses)
        return self

    def _limb_candidates(self, poses: Motion):
        """(columns, candidate values (K, c), moving-point mask, skin of the moving points)
        per limb: farthest-point samples of the limb's channels in ``poses``."""
        values = self._params(poses)
        bone_index = {n: i for i, n in enumerate(self.skin_.bone_names)}
        out = []
        for part, bones in body_parts(self.skeleton_).items():
            cols = np.array([k for k, (s, *_) in enumerate(self.layout_) if s in bones], dtype=int)
            if part == TRUNK or not len(cols):
                continue
            chosen = _farthest_points(values[:, cols], int(self.part_candidates))
            moving = self.skin_.weights[:, [bone_index[b] for b in bones if b in bone_index]].sum(axis=1) > 0
            skin = self.skin_
            sub = LinearBlendSkin(
                skin.rest_vertices[moving],
                skin.weights[moving],
                skin.bone_names,
                skin.rest_rotations,
                skin.rest_origins,
                batch_frames=256,
            )
            out.append((cols, values[chosen][:, cols], moving, sub))
        return out

    def _layout(self, skeleton: Skeleton):
        """(segment, channel index, kind) of every optimised parameter; kind r/t."""
        layout = []
        for i, d in enumerate(skeleton.root.order):
            layout.append(("root", i, "t" if d in TRANSLATION_DOFS else "r", (-np.inf, np.inf)))
        twists = spine_twists(skeleton)
        for name in self.bones:
            if name not in skeleton.bones:
                continue
            bone = skeleton.bones[name]
            for i, d in enumerate(bone.dofs):
                if d in ROTATION_DOFS:
                    lim = bone.limits[i] if i < len(bone.limits) else (-np.inf, np.inf)
                    margin = self.spine_twist_margin_deg if (name, i) in twists else self.limit_margin_deg
                    pad = np.radians(margin)
                    layout.append((name, i, "r", (float(lim[0]) - pad, float(lim[1]) + pad)))
        return layout

    def _balls(self):
        """(layout columns, Euler order) of every ball joint: a segment whose three rotation
        channels are all solved and whose middle angle may come within
        ``_BALL_MIDDLE_DEG`` of ±90° (its widened limits allow it, or it has none), where
        its Euler angles lock. Columns in the order of its DOFs."""
        out = []
        for name in ["root", *self.bones]:
            segment = self.skeleton_.root if name == "root" else self.skeleton_.bones.get(name)
            if segment is None:
                continue
            rot = [i for i, d in enumerate(segment.dofs) if d in ROTATION_DOFS]
            cols = {i: k for k, (s, i, kind, _) in enumerate(self.layout_) if s == name and kind == "r"}
            if len(rot) != 3 or not all(i in cols for i in rot):
                continue
            lo, hi = self.layout_[cols[rot[1]]][3]
            if max(abs(lo), abs(hi)) >= np.radians(90.0 - _BALL_MIDDLE_DEG):
                out.append((np.array([cols[i] for i in rot]), segment.rotation_order))
        return out

    def _solved_space(self, anchor):
        """The solver's variables about ``anchor`` (a channel vector): ``to_channels``
        (n, P) → (n, P) and the variables' value at the anchor. A ball joint's three
        variables are a rotation vector applied after the anchor's rotation (0 at the
        anchor); every other variable is its channel."""
        bases = [euler_to_matrix(anchor[cols], order) for cols, order in self.balls_]
        z0 = anchor.copy()
        for cols, _ in self.balls_:
            z0[cols] = 0.0

        def to_channels(zs):
            xs = np.array(zs, dtype=float)
            for (cols, order), base in zip(self.balls_, bases):
                turned = base @ Rotation.from_rotvec(xs[:, cols]).as_matrix()
                xs[:, cols] = anchor[cols] + _wrap(matrix_to_euler(turned, order) - anchor[cols])
            return xs

        return to_channels, z0

    def _check_fitted(self):
        if not hasattr(self, "skin_"):
            raise PipelineError("SilhouetteRefiner has not been fitted to an actor")

    # ------------------------------------------------------------------ objective
    def _get(self, motion: Motion) -> np.ndarray:
        return self._params(motion.select([0]))[0]

    def _params(self, motion: Motion) -> np.ndarray:
        """(F, n) optimised parameters of every frame."""
        zero = np.zeros(motion.n_frames)
        return np.stack(
            [motion.channels[s][:, i] if s in motion.channels else zero for s, i, _, _ in self.layout_], axis=1
        )

    def _motion(self, base: Motion, params: np.ndarray) -> Motion:
        """``base`` (one frame) repeated for every row of params (n, P)."""
        n = len(params)
        channels = {k: np.repeat(v[:1], n, axis=0) for k, v in base.channels.items()}
        values = [(s, i, params[:, k]) for k, (s, i, _, _) in enumerate(self.layout_)]
        for s, i, v in [*values, *((s, i, value) for (s, i), value in self.held_.items())]:
            if s not in channels:
                dofs = self.skeleton_.dofs(s)
                channels[s] = np.zeros((n, len(dofs)))
            channels[s][:, i] = v
        return Motion(np.arange(n), channels)

    def _points(self, base, params, offset) -> np.ndarray:
        pose = forward_kinematics(self.skeleton_, self._motion(base, params))
        offsets = np.broadcast_to(offset, (len(params), 3))
        return self.skin_.deform(pose.rotations, pose.starts, transform=ASF_TO_WORLD, offsets=offsets)

    def _data_terms(self, views, points, derivatives=None):
        """Data residuals (R,) of world points (P, 3) and, given the points' derivatives
        (n, P, 3) with respect to the n parameters, their Jacobian (R, n) by the chain rule:
        residual ← pixel (distance-transform gradient / contour direction) ← point (the
        camera's projection, differentiated numerically per point) ← parameter."""
        p = len(points)
        s = self.saturation
        res, jac = [], []
        for view in views:
            pix = view.camera.project(points)
            if derivatives is not None:
                dproj = projection_jacobian(view.camera, points, pix)  # (P, 2, 3)
            value, grad = view.inside(pix)
            value, slope = saturate(value, s)
            res.append(value / np.sqrt(p))
            if derivatives is not None:
                row = np.sum((grad * (slope / np.sqrt(p))[:, None])[:, :, None] * dproj, axis=1)
                jac.append(np.sum(derivatives * row[None], axis=2).T)
            dist, idx, direction = view.coverage(pix)
            c = np.sqrt(self.coverage_weight / max(len(view.contour), 1))
            dist, slope = saturate(dist, s)
            res.append(c * dist)
            if derivatives is not None:
                row = np.sum((direction * (c * slope / view.unit)[:, None])[:, :, None] * dproj[idx], axis=1)
                jac.append(np.sum(derivatives[:, idx] * row[None], axis=2).T)
        residuals = np.concatenate(res)
        return residuals if derivatives is None else (residuals, np.concatenate(jac, axis=0))

    def _data_terms_fast(self, views, points, derivatives, prior=None):
        """:meth:`_data_terms` for derivatives (3, P, n), with the pinhole derivative of the
        projection (the lens distortion's own slope left out: it changes the solver's steps a
        little, not the cost it minimises) and one look-up of the distance and its gradient.
        ``prior`` (residuals (n,), Jacobian (n, n)): appended, so the arrays are made once.
        ``derivatives`` is a function giving them, and the Jacobian returned is a function
        too, made only when called (a solver needs it at the steps it accepts, not at the
        others)."""
        p = len(points)
        s = self.saturation
        rows = sum(p + len(v.contour) for v in views) + (0 if prior is None else len(prior[0]))
        res = np.empty(rows)
        seen = []  # per view: what the Jacobian's chain rule needs of the residuals' work
        at = 0
        for view in views:
            cam = view.camera
            xc = points @ cam.R.T + cam.t
            pix = cam.project_camera_points(xc)
            value, grad = view.inside_field(pix)
            value, inside_slope = saturate(value, s)
            res[at : at + p] = value / np.sqrt(p)
            at += p
            dist, idx, direction = view.coverage(pix)
            c = np.sqrt(self.coverage_weight / max(len(view.contour), 1))
            dist, cover_slope = saturate(dist, s)
            res[at : at + len(idx)] = c * dist
            at += len(idx)
            seen.append((cam, xc, grad, inside_slope, idx, direction, c * cover_slope / view.unit))
        if prior is not None:
            res[at:] = prior[0]

        def jacobian():
            d = derivatives()
            jac = np.empty((rows, d.shape[2]))
            first = 0
            for cam, xc, grad, inside_slope, idx, direction, w_cover in seen:
                inv = 1.0 / np.where(np.abs(xc[:, 2]) > 1e-9, xc[:, 2], 1e-9)
                fx, fy = cam.K[0, 0], cam.K[1, 1]
                du = fx * inv[:, None] * (cam.R[0][None] - (xc[:, 0] * inv)[:, None] * cam.R[2][None])  # (P, 3)
                dv = fy * inv[:, None] * (cam.R[1][None] - (xc[:, 1] * inv)[:, None] * cam.R[2][None])
                w = inside_slope / np.sqrt(p)
                row = (grad[:, 0] * w)[:, None] * du + (grad[:, 1] * w)[:, None] * dv
                np.einsum("cpn,pc->pn", d, row, out=jac[first : first + p])
                first += p
                row = (direction[:, 0] * w_cover)[:, None] * du[idx] + (direction[:, 1] * w_cover)[:, None] * dv[idx]
                np.einsum("cpn,pc->pn", d[:, idx], row, out=jac[first : first + len(idx)])
                first += len(idx)
            if prior is not None:
                jac[first:] = prior[1]
            return jac

        return res, jacobian

    def _sigmas(self):
        scale = self.skeleton_.scale
        return np.array(
            [
                self.translation_sigma / scale if k == "t" else np.radians(self.rotation_sigma_deg)
                for _, _, k, _ in self.layout_
            ]
        )

    def _steps(self):
        scale = self.skeleton_.scale
        return np.array([0.005 / scale if k == "t" else np.radians(self.step_deg) for _, _, k, _ in self.layout_])

    def _turned(self, x, turns):
        """``x`` with the root orientation pre-multiplied by each rotation in ``turns``
        (K, 3, 3, ASF axes): the whole body turned about its root."""
        cols = [k for k, (seg, _, kind, _) in enumerate(self.layout_) if seg == "root" and kind == "r"]
        order = self.skeleton_.root.rotation_order  # the root's channels are never held
        c = axis_matrix(self.skeleton_, "root")
        local = c @ euler_to_matrix(x[cols], order) @ c.T
        angles = matrix_to_euler(c.T @ (np.asarray(turns) @ local) @ c, order)
        xs = np.repeat(x[None], len(turns), axis=0)
        xs[:, cols] = x[cols] + _wrap(angles - x[cols])
        return xs

    def _search_orientation(self, base, x, views, offset):
        """The whole body turned by each of 47 rotations (the cube's 24 and those turned 45°
        about the vertical, identity left out), scored by the data cost: the orientation
        of lowest cost and its cost, and the cost of ``x`` itself. A body turned 180°
        about the vertical (or upside down in a flip) casts much the same silhouettes,
        and the local solve cannot turn it back."""
        xs = self._turned(x, _TURNS)
        pts = self._points(base, np.vstack([x[None], xs]), offset)
        cost = np.array([float(np.sum(self._data_terms(views, p) ** 2)) for p in pts])
        best = int(np.argmin(cost[1:]))
        return xs[best], float(cost[1 + best]), float(cost[0])

    def _search_limbs(self, base, x, views, offset, lo, hi, fast: bool = False):
        """``x`` with each limb in turn replaced by the candidate configuration of lowest
        data cost (the current one included, so the cost never rises). Only the limb's own
        points move, so only they are skinned and scored; the coverage distances of the
        rest of the body are computed once per limb. ``fast``: every candidate's coverage
        in one array operation, from every ``_SEARCH_POINT_STEP``-th point of the limb."""
        p = len(self.skin_.rest_vertices)
        s = self.saturation
        for cols, values, moving, skin in self.parts_:
            if fast:
                x = self._search_limb_batch(base, x, views, offset, lo, hi, cols, values, moving, skin)
                continue
            xs, pts, fixed = self._limb_posed(base, x, offset, lo, hi, cols, values, moving, skin)
            cost = np.zeros(len(xs))
            for view in views:
                pix = view.camera.project(pts.reshape(-1, 3))
                inside = saturate(view.inside(pix, gradient=False), s)[0].reshape(len(xs), -1)
                cost += np.sum(inside**2, axis=1) / p
                rest = _rest_coverage(view, fixed)
                c = self.coverage_weight / max(len(view.contour), 1)
                for k, limb in enumerate(pix.reshape(len(xs), -1, 2)):
                    d = np.minimum(rest, _nearest(limb, view.contour)[0]) / view.unit
                    cost[k] += c * np.sum(saturate(d, s)[0] ** 2)
            x = xs[int(np.argmin(cost))]
        return x

    def _limb_posed(self, base, x, offset, lo, hi, cols, values, moving, skin):
        """``x`` and its candidates for one limb (K, n), the limb's points in each (K, m, 3)
        and the rest of the body's points in ``x``."""
        xs = np.repeat(x[None], len(values) + 1, axis=0)
        xs[1:, cols] = np.clip(x[cols] + _wrap(values - x[cols]), lo[cols], hi[cols])
        pose = forward_kinematics(self.skeleton_, self._motion(base, xs))
        pts = skin.deform(
            pose.rotations, pose.starts, transform=ASF_TO_WORLD, offsets=np.broadcast_to(offset, (len(xs), 3))
        )
        return xs, pts, self._points(base, x[None], offset)[0][~moving]

    def _view(self, camera, mask) -> _View:
        """The camera's silhouette prepared for the objective; the fast implementation keeps
        the last few, since a frame's masks are refined several times (every start, the
        second track, the tumble, each pass)."""
        if self.impl != "fast":
            return _View(camera, mask, self.n_contour)
        key = (id(camera), id(mask))
        hit = self.views_.get(key)
        if hit is None or hit[0] is not camera or hit[1] is not mask:
            if len(self.views_) >= _VIEWS_KEPT:
                self.views_.pop(next(iter(self.views_)))
            # the camera and the mask are kept with it, so their ids stay theirs
            hit = self.views_[key] = (camera, mask, _View(camera, mask, self.n_contour))
        return hit[2]

    def _search_limb_batch(self, base, x, views, offset, lo, hi, cols, values, moving, skin):
        """One limb of :meth:`_search_limbs`, coarse to fine: every candidate ranked on a
        subsample (the inside term of every ``_SEARCH_INSIDE_STEP``-th point of the limb;
        the coverage of every ``_SEARCH_CONTOUR_STEP``-th contour pixel by every
        ``_SEARCH_POINT_STEP``-th point, in one array operation), then the ``_SEARCH_KEEP``
        best (and the current configuration) scored exactly, as :meth:`_search_limbs`
        scores every one."""
        p = len(self.skin_.rest_vertices)
        s = self.saturation
        xs, pts, fixed = self._limb_posed(base, x, offset, lo, hi, cols, values, moving, skin)
        k = len(xs)
        coarse, rests = np.zeros(k), []
        inside_points = pts[:, ::_SEARCH_INSIDE_STEP]
        cover_points = pts[:, ::_SEARCH_POINT_STEP]
        for view in views:
            value = view.inside_field(view.camera.project(inside_points.reshape(-1, 3)))[0]
            coarse += np.sum(saturate(value, s)[0].reshape(k, -1) ** 2, axis=1) * _SEARCH_INSIDE_STEP / p
            rest = _rest_coverage(view, fixed)
            rests.append(rest)
            contour = view.contour[::_SEARCH_CONTOUR_STEP]
            limb = view.camera.project(cover_points.reshape(-1, 3))
            nearest = np.sqrt(cdist(contour, limb, "sqeuclidean").reshape(len(contour), k, -1).min(axis=2)).T
            d = np.minimum(rest[::_SEARCH_CONTOUR_STEP][None], nearest) / view.unit
            coarse += self.coverage_weight / max(len(contour), 1) * np.sum(saturate(d, s)[0] ** 2, axis=1)
        keep = np.union1d(np.argsort(coarse)[:_SEARCH_KEEP], [0])
        cost = np.zeros(len(keep))
        for view, rest in zip(views, rests):
            pix = view.camera.project(pts[keep].reshape(-1, 3)).reshape(len(keep), -1, 2)
            value = saturate(view.inside_field(pix.reshape(-1, 2))[0], s)[0].reshape(len(keep), -1)
            cost += np.sum(value**2, axis=1) / p
            c = self.coverage_weight / max(len(view.contour), 1)
            for i in range(len(keep)):
                d = np.minimum(rest, _nearest(pix[i], view.contour)[0]) / view.unit
                cost[i] += c * np.sum(saturate(d, s)[0] ** 2)
        return xs[keep[int(np.argmin(cost))]]

    def _race(self, base, x_starts, views, offset, sigma, z_lo, z_hi):
        """The starts solved with the analytic Jacobian (:class:`PosedSkin`) and the small
        bounded Levenberg–Marquardt solver, raced: each gets ``_RACE_NFEV`` evaluations,
        then only the one of lowest cost runs on to ``max_nfev``. Starts that begin apart
        rarely swap places after a few steps, and the losers' remaining evaluations were
        most of a frame's time. Returns (start, cost, channels, evaluations) per start."""
        solvers = []
        for x0 in x_starts:
            to_channels, z0 = self._solved_space(x0)
            frame = self.posed_.frame(self._motion(base, x0[None]), x0)
            solvers.append(
                (BoundedLM(self._fast_objective(frame, views, offset, z0, sigma), z0, z_lo, z_hi, sigma), to_channels)
            )
        if len(solvers) > 1:
            for lm, _ in solvers:
                lm.run(min(_RACE_NFEV, self.max_nfev))
        min(solvers, key=lambda sv: sv[0].cost)[0].run(self.max_nfev)
        return [(s, lm.cost, to_channels(lm.x[None])[0], lm.nfev) for s, (lm, to_channels) in enumerate(solvers)]

    def _fast_objective(self, frame, views, offset, z0, sigma):
        prior = 1.0 / sigma

        prior_jac = np.diag(prior)

        def fun(z):
            pts, derivatives = frame.points_deferred(z, offset)
            return self._data_terms_fast(views, pts, derivatives, ((z - z0) * prior, prior_jac))

        return fun

    def _placed(self, base, x_starts, offset, cameras, masks):
        """The starts after the first moved (root translation) to where the root tracker
        places their own pose in these silhouettes. The root was placed for the
        estimate's pose; another pose carries its body elsewhere about the root (upside
        down, the body hangs on the other side of the pelvis)."""
        root = self.skeleton_.root.order
        cols = {
            k: TRANSLATION_DOFS.index(root[i])
            for k, (seg, i, kind, _) in enumerate(self.layout_)
            if seg == "root" and kind == "t"
        }
        if len(cols) != 3:
            return x_starts
        xs = np.array(x_starts, dtype=float)
        pts = self._points(base, xs, offset)
        tracker, named = RootTracker(), {c.name: m for c, m in zip(cameras, masks)}
        for s in range(1, len(xs)):
            # the body's world points stand in for points about the root: the position
            # found is then the world shift that puts them over the silhouettes
            shift = tracker.locate(cameras, named, pts[s])[0]
            if shift is not None:
                asf = world_to_asf_root(shift[None], self.skeleton_.scale)[0]
                for k, axis in cols.items():
                    xs[s, k] += asf[axis]
        return list(xs)

    # ------------------------------------------------------------------ solving
    def refine(
        self,
        motion: Motion,
        cameras,
        masks,
        skeleton: Skeleton | None = None,
        starts=(),
        offset=None,
        previous: Motion | None = None,
        search: bool = True,
    ):
        """Refined one-frame motion (on ``skeleton``) and an info dict.

        ``motion``: the estimate (one frame; its root placed); ``masks``: one per camera;
        ``starts``: extra one-frame motions (same skeleton) tried as starting points;
        ``offset``: world offset added after ASF → world; ``previous``: the neighbouring
        frame's answer (tracking), tried as a start too. Each start is held near itself by
        the prior; the lowest cost wins. ``search``: the estimate's limbs are first searched
        over the candidates of :meth:`fit` (if it was given poses).
        """
        # every array here is small (thousands of points, ≈ 50 parameters): BLAS threads
        # only spin, and the machine's cores are for the refinement's worker processes
        with one_blas_thread():
            return self._refine(motion, cameras, masks, skeleton, starts, offset, previous, search)

    def _refine(self, motion, cameras, masks, skeleton, starts, offset, previous, search):
        self._check_fitted()
        t0 = time.perf_counter()
        if motion.n_frames != 1:
            raise PipelineError(f"refine takes one frame, got {motion.n_frames}")
        if len(masks) != len(cameras):
            raise PipelineError(f"{len(cameras)} cameras but {len(masks)} masks")
        own = skeleton is None or skeleton is self.skeleton_
        if not own and self.impl == "fast":
            # a model carries its own copy of its actor's skeleton: the same, read twice
            if self.known_skeleton_[0] is not skeleton:
                self.known_skeleton_ = (skeleton, _same_skeleton(skeleton, self.skeleton_))
            own = self.known_skeleton_[1]

        def to_actor(m):
            return m if own else retarget(skeleton, m, self.skeleton_)

        base = to_actor(motion)
        views = [v for v in (self._view(c, m) for c, m in zip(cameras, masks)) if not v.empty]
        offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        if not views:
            return motion, {
                "cost_before": np.nan,
                "cost_after": np.nan,
                "seconds": 0.0,
                "start": -1,
                "turned": False,
                "nfev": 0,
            }
        lo = np.array([b[0] for *_, b in self.layout_])
        hi = np.array([b[1] for *_, b in self.layout_])
        rotation = np.array([k == "r" for _, _, k, _ in self.layout_])
        finite = np.isfinite(lo) & np.isfinite(hi)
        centre = np.where(finite, 0.5 * (np.where(finite, lo, 0) + np.where(finite, hi, 0)), 0.0)
        # angles are periodic and motions are unwrapped over frames (a channel may read
        # 480°): compare and bound every angle as its equivalent nearest the limits' centre
        x_prior = np.where(rotation, centre + _wrap(self._get(base) - centre), self._get(base))

        def near_prior(m):
            x = self._get(to_actor(m))
            return np.where(rotation, x_prior + _wrap(x - x_prior), x)

        sigma = self._sigmas()
        steps = self._steps()
        candidates = [base, *[to_actor(m) for m in starts]]
        if previous is not None:
            candidates.append(to_actor(previous))

        span = hi - lo
        margin = np.where(np.isfinite(span), np.minimum(1e-6, span * 1e-3), 0)
        free = np.zeros(len(lo), dtype=bool)
        for cols, _ in self.balls_:
            free[cols] = True
        # a ball joint has no box: neither its start nor its limb candidates are clipped
        lo_start = np.where(free, -np.inf, lo + margin)
        hi_start = np.where(free, np.inf, hi - margin)
        z_lo, z_hi = np.where(free, -np.inf, lo), np.where(free, np.inf, hi)

        def data_cost(x):
            if self.posed_ is not None:
                _, z = self._solved_space(x)
                points = self.posed_.frame(self._motion(base, x[None]), x).points(z, offset, derivatives=False)
            else:
                points = self._points(base, x[None], offset)[0]
            return 0.5 * float(np.sum(self._data_terms(views, points) ** 2))

        def solve(x0):
            to_channels, z0 = self._solved_space(x0)

            def fun(z):
                data = self._data_terms(views, self._points(base, to_channels(z[None]), offset)[0])
                return np.concatenate([data, (z - z0) / sigma])

            def jac(z):
                # skinning is linear in the bone transforms, so one batched pass over z and
                # its n one-step perturbations gives every point's derivative to first order
                zs = z[None] + np.diag(steps)
                back = zs.diagonal() > z_hi  # step backwards where the forward step leaves the bounds
                zs[back, back] = z[back] - steps[back]
                h = np.where(back, -steps, steps)
                pts = self._points(base, to_channels(np.vstack([z[None], zs])), offset)
                derivatives = (pts[1:] - pts[0]) / h[:, None, None]
                _, data_jac = self._data_terms(views, pts[0], derivatives)
                return np.vstack([data_jac, np.diag(1.0 / sigma)])

            res = least_squares(
                fun,
                z0,
                jac=jac,
                bounds=(z_lo, z_hi),
                x_scale=sigma,
                max_nfev=self.max_nfev,
                method="trf",
                tr_solver="exact",
            )
            return float(res.cost), to_channels(res.x[None])[0], int(res.nfev)

        x_starts = [
            np.clip(near_prior(start) if s else x_prior, lo_start, hi_start) for s, start in enumerate(candidates)
        ]
        turned = None
        if search and self.search_orientation:
            x_turned, cost_turned, cost_own = self._search_orientation(base, x_starts[0], views, offset)
            if cost_turned < cost_own:  # only then is a turned body worth a solve of its own
                turned = len(x_starts)
                x_starts.append(x_turned)
        if self.place_starts and len(x_starts) > 1:
            x_starts = self._placed(base, x_starts, offset, cameras, masks)
        searched = {0, turned}
        if previous is not None and self.search_previous:
            searched.add(len(candidates) - 1)
        for s, x0 in enumerate(x_starts):
            if s in searched and search and self.parts_:
                x_starts[s] = self._search_limbs(base, x0, views, offset, lo_start, hi_start, fast=self.impl == "fast")
        # each start is held near itself: the prior regularises what silhouettes cannot see
        # (spine twist, clavicles), and a far-off estimate must not drag a good start (the
        # neighbour's answer) towards it, nor a bad neighbour a good estimate
        if self.posed_ is not None:
            results = self._race(base, x_starts, views, offset, sigma, z_lo, z_hi)
        else:
            results = [(s, *solve(x0)) for s, x0 in enumerate(x_starts)]
        s, cost, x, _ = min(results, key=lambda r: r[1])
        refined = self._motion(base, x[None])
        refined.frame_ids = motion.frame_ids.copy()
        if not own:
            refined = retarget(self.skeleton_, refined, skeleton)
        info = {
            "cost_before": data_cost(x_prior),
            "cost_after": cost,
            "start": s,
            "turned": s == turned,
            "nfev": int(sum(r[3] for r in results)),
            "seconds": time.perf_counter() - t0,
        }
        return refined, info

    def refine_motion(
        self,
        motion: Motion,
        cameras,
        masks_per_camera,
        skeleton=None,
        starts_per_frame=None,
        offsets=None,
        progress=None,
    ):
        """Refine every frame of ``motion``; ``masks_per_camera[c][f]`` is frame f's mask in
        camera c. Returns the refined motion and per-frame info lists."""
        frames, infos = [], []
        for f in range(motion.n_frames):
            starts = starts_per_frame[f] if starts_per_frame is not None else ()
            off = None if offsets is None else offsets[f]
            m, info = self.refine(
                motion.select([f]), cameras, [masks[f] for masks in masks_per_camera], skeleton, starts, off
            )
            frames.append(m)
            infos.append(info)
            if progress is not None:
                progress.update(1)
        return concatenate_motions(frames, motion.frame_ids), infos


def _same_skeleton(a: Skeleton, b: Skeleton) -> bool:
    """Whether two skeletons pose alike from the same channels (the same segments, channels,
    axes, directions and lengths), so a motion needs no retargeting between them."""

    def bone(x):
        return (
            x.name,
            tuple(x.dofs),
            x.axis_order,
            tuple(np.round(x.axis, 9)),
            tuple(np.round(x.direction, 9)),
            round(float(x.length), 9),
        )

    def skeleton(s):
        root = s.root
        return (
            s.scale,
            tuple(root.order),
            root.axis_order,
            tuple(np.round(root.position, 9)),
            tuple(np.round(root.orientation, 9)),
            sorted(bone(x) for x in s.bones.values()),
            sorted((k, tuple(v)) for k, v in s.children.items()),
        )

    return skeleton(a) == skeleton(b)


def _rest_coverage(view, fixed):
    """Each contour pixel's distance to the nearest of the ``fixed`` points (those a limb
    search does not move), in pixels; infinite without any."""
    if not len(fixed):
        return np.full(len(view.contour), np.inf)
    return _nearest(view.camera.project(fixed), view.contour)[0]


def _nearest(points, queries):
    """Distance from each query to its nearest point, and that point's index. A tree is
    built for every evaluation and queried a few hundred times: unbalanced, uncompacted
    nodes build about a fifth faster and find the same neighbours."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False).query(queries, k=1)


def saturate(distances, s):
    """s·tanh(d / s) and its slope: distances beyond ~s (segmentation blobs, shadows, holes)
    stop pulling; s = 0 leaves them as they are."""
    if not s:
        return distances, np.ones_like(distances)
    t = np.tanh(distances / s)
    return s * t, 1.0 - t * t


def _cube_turns() -> np.ndarray:
    """The 24 rotations of the cube and the same turned 45° about the ASF vertical (y),
    identity excluded: (47, 3, 3)."""
    cube = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[range(3), perm] = signs
            if np.linalg.det(m) > 0:
                cube.append(m)
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    yaw = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    turns = np.concatenate([np.array(cube), yaw @ np.array(cube)])
    keep = ~np.all(np.isclose(turns, np.eye(3)), axis=(1, 2))
    return turns[keep]


_TURNS = _cube_turns()
_BALL_MIDDLE_DEG = 15.0
_TWIST_AXIS_DEG = 30.0  # a channel is a bone's twist when its axis is this close to the bone


def spine_twists(skeleton: Skeleton) -> set[tuple[str, int]]:
    """(bone, DOF index) of the spine's twist channels: for each segment on the way from
    the root to where a limb hangs (:func:`pipeline.motion.body_parts`), the rotation DOF
    whose axis, in the segment's own frame, lies within ``_TWIST_AXIS_DEG`` of its bone."""
    parents = skeleton.parents
    spine: set[str] = set()
    for part, bones in body_parts(skeleton).items():
        if part == TRUNK or not bones:
            continue
        name = parents.get(bones[0], "root")
        while name != "root" and name in skeleton.bones:
            spine.add(name)
            name = parents.get(name, "root")
    out = set()
    for name in spine:
        bone = skeleton.bones[name]
        local = axis_matrix(skeleton, name).T @ np.asarray(bone.direction, dtype=float)
        local /= max(np.linalg.norm(local), 1e-12)
        for i, d in enumerate(bone.dofs):
            if d in ROTATION_DOFS and abs(local["xyz".index(d[1])]) >= np.cos(np.radians(_TWIST_AXIS_DEG)):
                out.add((name, i))
    return out


_HOLD_MIN_POSES = 10  # fewer poses say too little of which channels a performer never moves
_IMPLS = ("fast", "legacy")
_REMAP_WIDTH = 1024
_RACE_NFEV = 4  # evaluations every start of the fast implementation gets before the best runs on
_VIEWS_KEPT = 16  # prepared silhouettes kept by the fast implementation: a few frames of four views
# the fast limb search's first, coarse ranking: every 4th point of the limb inside the silhouettes,
# every 8th point's coverage of every 4th contour pixel; then the best 8 are scored exactly
_SEARCH_INSIDE_STEP, _SEARCH_POINT_STEP, _SEARCH_CONTOUR_STEP, _SEARCH_KEEP = 4, 8, 4, 8


def _farthest_points(values, k: int) -> np.ndarray:
    """Indices of k rows of ``values`` (angles) chosen by farthest-point sampling (wrapped
    distances), starting from the row nearest the mean: a spread of configurations that
    keeps the rare ones, which uniform subsampling of a take would drop."""
    values = np.asarray(values, dtype=float)
    k = min(k, len(values))
    first = int(np.argmin(np.linalg.norm(_wrap(values - values.mean(axis=0)), axis=1)))
    chosen = [first]
    dist = np.linalg.norm(_wrap(values - values[first]), axis=1)
    for _ in range(k - 1):
        j = int(np.argmax(dist))
        if dist[j] <= 0:
            break
        chosen.append(j)
        dist = np.minimum(dist, np.linalg.norm(_wrap(values - values[j]), axis=1))
    return np.array(chosen, dtype=int)


def _wrap(angles):
    """Angles brought into [-π, π)."""
    return (np.asarray(angles) + np.pi) % (2 * np.pi) - np.pi


def concatenate_motions(frames, frame_ids) -> Motion:
    keys = frames[0].channels.keys()
    return Motion(
        np.asarray(frame_ids).copy(), {k: np.concatenate([m.channels[k] for m in frames], axis=0) for k in keys}
    )
