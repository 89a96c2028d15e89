"""Fit a CMU-style skeleton inside an actor's mesh or scan from the geometry alone.

A real scan carries no landmarks, so joint centres come from the shape of the body of an
actor standing roughly upright in a T- or A-pose:

* **Body frame.** Up is the long axis of the surface (PCA), its sign the end with two
  separate legs; facing is the horizontal axis of least spread, its sign the way the feet
  point. Both can be overridden. Everything below works in the canonical frame: metres,
  +Y up, facing +Z, the actor's left on +X (ASF axes, CMU left = actor's left), the floor
  at y = 0.
* **Legs and trunk** come from horizontal cross-sections: the two leg sections are
  tracked upwards until they merge at the crotch; the ankle is where the section starts
  to grow into the foot; the neck is the narrowest section below the head and its base
  where the section doubles into the shoulders.
* **Arms** are traced from the fingertip inwards with cross-sections perpendicular to the
  arm's own centre line, so a T-pose and an A-pose are handled alike; the wrist is the
  narrowest section behind the hand, the elbow the bend of the centre line and the
  shoulder the point of the upper-arm axis nearest to a trunk-based estimate.
* Joints that cross-sections do not show (the hip centre inside the pelvis, the knee
  along a straight leg, the skull base) use proportions between measured landmarks (the
  crotch, the ankles, the neck base, the crown), so non-uniform scaling and longer limbs
  carry over.

:func:`fit_skeleton` then turns joint positions into an actor skeleton that keeps the
template's hierarchy, DOFs, axes and rest directions (its T-pose rest), with fitted bone
lengths, plus a one-frame bind motion whose FK lands on the joints. Keeping the rest
directions is what lets any take of the template play on the actor unchanged (in Blender,
an Action's pose-bone rotations are relative to the rest frames). A 3-DOF bone's twist is
chosen so that its hinge child (elbow, knee) can bend exactly into the mesh's pose; a bone
whose DOFs still cannot reach (CMU's twist-only wrist against a bent hand) keeps its best
angles, its end misses by a little, which is reported, and its children aim from there.
"""

from __future__ import annotations

import numpy as np

from ..core import PipelineError
from ..motion import Skeleton
from .body_frame import detect_body_frame, surface_samples
from .joint_finder import JointFinder
from .template_fit import fit_skeleton

MIN_POINTS = 500


class SkeletonFitter:
    """Detect the body frame, find the joints and fit ``template`` to an actor.

    Parameters: ``up``/``front`` ("+Y", "-Z", … or None to detect), ``n_samples`` surface
    samples for a mesh, ``random_state``. After ``fit(vertices, faces)``: ``frame_``
    (:class:`BodyFrame`), ``joints_`` (canonical landmark positions), ``skeleton_``,
    ``bind_``, ``targets_``, ``residuals_``, ``info_``.
    """

    def __init__(self, up=None, front=None, n_samples: int = 60000, random_state: int = 0):
        self.up = up
        self.front = front
        self.n_samples = n_samples
        self.random_state = random_state

    def fit(self, vertices, faces=None, template: Skeleton | None = None):
        vertices = validate_points(vertices)
        samples = surface_samples(vertices, faces, self.n_samples, self.random_state)
        self.frame_ = detect_body_frame(samples, self.up, self.front)
        # the floor is the lowest vertex, not the lowest random surface sample
        floor = float(self.frame_.to_canonical(vertices)[:, 1].min())
        self.frame_.origin = self.frame_.origin + floor * self.frame_.rotation[1]
        canon = self.frame_.to_canonical(samples)
        finder = JointFinder().fit(canon)
        self.joints_ = finder.joints_
        self.info_ = finder.info_
        self.chains_ = finder.chains_
        self.spine_curve_ = finder.spine_curve_
        if template is not None:
            result = fit_skeleton(template, self.joints_, finder.spine_curve_)
            self.skeleton_ = result.skeleton
            self.bind_ = result.bind
            self.targets_ = result.targets
            self.residuals_ = result.residuals
        return self


def validate_points(points) -> np.ndarray:
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PipelineError(f"expected points of shape (n, 3), got {points.shape}")
    if len(points) < MIN_POINTS:
        raise PipelineError(f"only {len(points)} points: too few to fit a skeleton (at least {MIN_POINTS} are needed)")
    bad = ~np.all(np.isfinite(points), axis=1)
    if np.any(bad):
        raise PipelineError(
            f"{int(bad.sum())} points have NaN or infinite coordinates (first: point {int(np.argmax(bad))})"
        )
    extent = np.ptp(points, axis=0)
    if np.sort(extent)[0] < 1e-3 * max(extent.max(), 1e-12):
        raise PipelineError("the points lie on a line or a plane: a body has volume")
    return points
