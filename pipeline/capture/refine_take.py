"""Tracking a take: every frame refined by :class:`SilhouetteRefiner`, in alternating
passes, each frame also starting from its neighbour's answer; a second track follows the
body facing the other way, a spinning root is carried on and a frame that fits much worse
than the pass so far is tumbled (see :func:`refine_sequence`)."""

from __future__ import annotations

import numpy as np

from ..core import PipelineError, asf_to_world, axis_rotation, project_to_rotation, rotation_angle
from ..learn import rotations_to_motion
from ..motion import local_rotations, root_translation
from .refine_frame import SilhouetteRefiner
from .root_tracking import world_to_asf_root

_EXTRAPOLATE_MIN_DEG = 5.0
_TUMBLE_FLOOR = 1.0  # a well-fitted real frame costs about 1: ratios of costs below that say nothing


def _turned_round(rotations) -> np.ndarray:
    """Local rotations (B, 3, 3) with the root turned 180° about the ASF vertical (y)."""
    out = np.array(rotations, dtype=float)
    out[0] = axis_rotation("y", np.pi) @ out[0]
    return out


def _tumble_due(refiner: SilhouetteRefiner, cost: float, costs) -> bool:
    """Whether a tracked frame refined to ``cost`` is to be tumbled, after the frames of
    the pass before it cost ``costs`` (the frame before's last): see
    :class:`SilhouetteRefiner`'s ``tumble_ratio``, ``tumble_typical`` and ``tumble_cost``."""
    if not costs or not np.all(np.asarray(refiner.tumble_deg) > 0):
        return False
    return bool(
        (refiner.tumble_ratio > 0 and cost > refiner.tumble_ratio * max(costs[-1], _TUMBLE_FLOOR))
        or (refiner.tumble_typical > 0 and cost > refiner.tumble_typical * max(float(np.median(costs)), _TUMBLE_FLOOR))
        or cost > refiner.tumble_cost
    )


def _tumbled(rotations, angle) -> np.ndarray:
    """(6·A, B, 3, 3): local rotations (B, 3, 3) with the root turned by ±each of the A
    angles in ``angle`` (radians, one or several) about each of its own axes."""
    turns = [(a, s * t) for t in np.atleast_1d(angle) for a in "xyz" for s in (1.0, -1.0)]
    out = np.repeat(np.asarray(rotations, dtype=float)[None], len(turns), axis=0)
    for k, (axis, t) in enumerate(turns):
        out[k, 0] = out[k, 0] @ axis_rotation(axis, t)
    return out


class _OtherHeading:
    """The second track of :func:`refine_rotations`: the body facing the other way.

    A body turned 180° about the vertical casts much the same silhouettes, and a wrong
    heading, once taken, is kept for as long as the poses stay alike (a performer standing
    still at the start of a take). One frame's costs cannot tell the two apart reliably
    (a turned body can fit one frame better by bending its limbs); a run of frames that
    all fit clearly better can.
    """

    def __init__(self, refiner: SilhouetteRefiner, model):
        self.refiner, self.model = refiner, model
        self.other = None  # the other heading's last answer (B, 3, 3)
        self.run = []  # its consecutive frames that fit better: (frame, rotations, world, info, main info)

    def step(self, f, fresh, answer_rotations, estimate, root, cameras, masks, info, answer):
        """Track frame ``f`` facing the other way of this frame's answer ``answer_rotations``
        (cost in ``info``); ``fresh`` when the frame before was not refined. Returns the
        frames the other heading takes over, [(frame, rotations, world, its info, the info
        it replaces)], or []."""
        refiner, model = self.refiner, self.model
        starts = ()
        if fresh or self.other is None:
            # this frame's answer and its estimate, both turned round: the answer is nearer
            # when the estimate was already wrong, but its limbs were bent to fit the wrong
            # heading (the limb search puts them back)
            self.other = _turned_round(answer_rotations)
            starts = (rotations_to_motion(model, _turned_round(estimate)[None], root, [0]),)
            self.run = []
        alt, alt_info = refiner.refine(
            rotations_to_motion(model, self.other[None], root, [0]),
            cameras,
            masks,
            model.skeleton,
            starts,
            search=bool(starts),
        )
        self.other, world = answer(alt)
        if np.degrees(rotation_angle(answer_rotations[0].T @ self.other[0])) < 90.0:
            self.other = None  # it turned back to this heading: start afresh next frame
            return []
        if alt_info["cost_after"] >= info["cost_after"]:
            self.run = []
            return []
        self.run.append((f, self.other.copy(), world, alt_info, info))
        window = self.run[-refiner.heading_window :]
        if len(window) < refiner.heading_window or sum(
            r[3]["cost_after"] for r in window
        ) >= refiner.heading_ratio * sum(r[4]["cost_after"] for r in window):
            return []
        self.other, self.run = None, []
        return window


def refine_rotations(
    refiner: SilhouetteRefiner,
    model,
    rotations,
    world,
    cameras,
    masks_rows,
    progress=None,
    start_rotations=None,
    track: bool = False,
    previous=None,
    search: bool = True,
    extrapolate: bool = True,
):
    """Refine per-frame local rotations (N, B, 3, 3) in ``model.bone_names`` order and world
    root positions (N, 3) against ``masks_rows[f][c]`` (camera c's mask, or None when the view
    is missing). Frames with no root position or no view are left as they are.
    ``start_rotations`` (N, K, B, 3, 3): extra starting poses per frame (e.g. the
    estimator's ``candidates``), placed at the frame's root.
    ``track``: the previous frame's refined pose (``previous``, (B, 3, 3), stands in for the
    frame before the first, e.g. the last of an earlier batch) is also a start: footage
    moves little between frames, so the last answer is usually closer than any retrieved
    pose, and the estimate stays a start so a lost track can recover.
    ``search``: limb search of each estimate (see :class:`SilhouetteRefiner`).
    ``track`` and ``search`` together run the reversed-heading track of the refiner's
    ``heading_window``; a frame it took over has ``info["reversed"]``.
    ``extrapolate``: when tracking and the root of the last two frames' answers turned by 5°
    or more, the last answer with the root turned once more is a start too.
    Returns refined copies of both and the per-frame info dicts."""
    rotations = np.array(rotations, dtype=float)
    world = np.array(world, dtype=float)
    infos = []
    last = None if previous is None else np.asarray(previous, dtype=float)
    costs = []  # the refined costs of the frames of this pass so far, in order
    ahead, done = None, set()
    heading = _OtherHeading(refiner, model) if track and search and refiner.heading_window > 0 else None
    estimates = rotations.copy()

    def answer(refined):
        names, local = local_rotations(model.skeleton, refined)
        index = {n: j for j, n in enumerate(names)}
        return (
            local[0, [index[n] for n in model.bone_names]],
            asf_to_world(root_translation(model.skeleton, refined)[0] * model.skeleton.scale),
        )

    for f in range(len(rotations)):
        views = [(c, m) for c, m in zip(cameras, masks_rows[f]) if m is not None]
        info = {
            "cost_before": np.nan,
            "cost_after": np.nan,
            "seconds": 0.0,
            "start": -1,
            "turned": False,
            "reversed": False,
            "tumbled": False,
            "nfev": 0,
        }
        if views and np.all(np.isfinite(world[f])):
            cams, masks = [c for c, _ in views], [m for _, m in views]
            root = world_to_asf_root(world[f : f + 1], model.skeleton.scale)
            motion = rotations_to_motion(model, rotations[f : f + 1], root, [0])
            starts = []
            if start_rotations is not None:
                k = len(start_rotations[f])
                many = rotations_to_motion(model, np.asarray(start_rotations[f]), np.repeat(root, k, 0), np.arange(k))
                starts = [many.select([j]) for j in range(k)]
            before = None
            if track and last is not None:
                before = rotations_to_motion(model, last[None], root, [0])
                if extrapolate and ahead is not None and f - 1 in done:
                    starts.append(rotations_to_motion(model, ahead[None], root, [0]))
            refined, info = refiner.refine(motion, cams, masks, model.skeleton, starts, previous=before, search=search)
            info["reversed"] = info["tumbled"] = False
            if before is not None and f - 1 in done and _tumble_due(refiner, info["cost_after"], costs):
                turned = _tumbled(last, np.radians(refiner.tumble_deg))
                many = rotations_to_motion(model, turned, np.repeat(root, len(turned), 0), np.arange(len(turned)))
                alt, alt_info = refiner.refine(
                    many.select([0]),
                    cams,
                    masks,
                    model.skeleton,
                    [many.select([j]) for j in range(1, len(turned))],
                    search=False,
                )
                if alt_info["cost_after"] < info["cost_after"]:
                    alt_info["nfev"] += info["nfev"]
                    refined, info = alt, {**alt_info, "reversed": False, "tumbled": True}
            costs.append(info["cost_after"])
            rotations[f], world[f] = answer(refined)
            ahead = None
            if last is not None and f - 1 in done:
                # the root turning at constant speed: in a spin or a flip the body turns 20–50°
                # between frames, too far for the local solve from the last answer alone. The
                # limbs are left as they are: carried on, a dancer's limbs overshoot
                step = last[0].T @ rotations[f][0]
                if np.degrees(rotation_angle(step)) >= _EXTRAPOLATE_MIN_DEG:
                    ahead = rotations[f].copy()
                    ahead[0] = project_to_rotation(rotations[f][0] @ step)
            last = rotations[f].copy()
            if heading is not None:
                taken = heading.step(f, f - 1 not in done, last, estimates[f], root, cams, masks, info, answer)
                for g, rot, pos, alt_info, main_info in taken:
                    rotations[g], world[g] = rot, pos
                    main_info.clear()
                    main_info.update(alt_info, reversed=True)
                if taken:
                    last, ahead = rotations[f].copy(), None
            done.add(f)
        infos.append(info)
        if progress is not None:
            progress.update(1)
    return rotations, world, infos


class _InOrder:
    """``rows`` read in ``order``, without reading them all first (a dataset's masks are read
    chunk by chunk as they are asked for)."""

    def __init__(self, rows, order):
        self.rows, self.order = rows, order

    def __len__(self):
        return len(self.order)

    def __getitem__(self, i):
        return self.rows[self.order[i]]


def refine_sequence(
    refiner: SilhouetteRefiner,
    model,
    rotations,
    world,
    cameras,
    masks_rows,
    passes: int = 3,
    progress=None,
    start_rotations=None,
    search_passes: int = 1,
    extrapolate: bool = True,
):
    """Refine consecutive frames of a take with tracking, ``passes`` times, alternating
    forwards and backwards. A frame that converged hands its pose to its neighbours in both
    directions, so one well-fitted frame repairs the frames before it as well as after it;
    each pass starts from the last one's answers. The first
    ``search_passes`` passes search the limbs of their starting estimates. Arguments and
    returns as :func:`refine_rotations`; the infos are the last pass's."""
    if passes < 1:
        raise PipelineError(f"refinement passes must be 1 or more, got {passes}")
    rotations = np.array(rotations, dtype=float)
    world = np.array(world, dtype=float)
    n = len(rotations)
    infos = []
    for p in range(passes):
        order = np.arange(n) if p % 2 == 0 else np.arange(n)[::-1]
        starts = start_rotations if p == 0 else None
        out, out_world, infos = refine_rotations(
            refiner,
            model,
            rotations[order],
            world[order],
            cameras,
            _InOrder(masks_rows, order),
            None,
            starts,
            track=True,
            search=p < search_passes,
            extrapolate=extrapolate,
        )
        rotations[order], world[order] = out, out_world
        infos = [infos[i] for i in np.argsort(order)]
        if progress is not None:
            progress.update(n)
    return rotations, world, infos
