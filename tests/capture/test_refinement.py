"""Silhouette refinement: a known pose of a built actor is rendered in the calibrated rig at
1/16 scale, a few bones are turned 20° away, and refining against the masks brings them back."""

import numpy as np
import pytest
from support import ASSETS, run_cli

from pipeline.actor.build import load_actor
from pipeline.actor.skinning import bone_frames
from pipeline.cameras.calibration import load_calibration
from pipeline.capture.refine_frame import SilhouetteRefiner, concatenate_motions
from pipeline.core.axes import ASF_TO_WORLD
from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import load_motion
from pipeline.motion.metrics import evaluate_motions
from pipeline.render.raster import RasterRenderer

RIG = ASSETS / "calib" / "pose2sim_Calib_scene.toml"
WALK = ASSETS / "cmu" / "02_01.amc"
PERTURBED = (("lhumerus", 2), ("rfemur", 0), ("lowerback", 0), ("rradius", 0))


@pytest.fixture(scope="module")
def actor(tmp_path_factory):
    out = tmp_path_factory.mktemp("refine") / "male"
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        ASSETS / "actors" / "male.obj",
        "--asf",
        ASSETS / "cmu" / "02.asf",
        "--out",
        out,
        "--no-blend",
    )
    assert proc.returncode == 0, proc.stderr
    return load_actor(out)


def _scene(actor, channels_deg=None, frame=60, scale=1 / 16):
    """The walk's ``frame`` rendered at ``scale``; ``channels_deg``: {bone: values} set on
    it first."""
    cameras = [c.scaled(scale) for c in load_calibration(RIG)]
    skel, walk = load_motion(WALK)
    truth = actor.motion_for(walk.select([frame]), skel)
    for bone, values in (channels_deg or {}).items():
        truth.channels[bone][0] = np.radians(values)
    root = actor.skeleton.root.order
    for d in ("tx", "ty", "tz"):
        truth.channels["root"][:, root.index(d)] = 0.0
    centre = np.mean([-(c.R.T @ c.t) for c in cameras], axis=0)
    offset = np.array([centre[0], centre[1], 1.0])
    _, rot, org = bone_frames(actor.skeleton, truth)
    verts = actor.skin.deform(rot, org, transform=ASF_TO_WORLD, offsets=offset[None])[0]
    masks = RasterRenderer(cameras).render(verts, actor.faces)
    return cameras, truth, offset, masks


def _perturb(actor, truth, degrees=20.0):
    bad = truth.select([0])
    for bone, channel in PERTURBED:
        dofs = actor.skeleton.bones[bone].dofs
        lo, hi = actor.skeleton.bones[bone].limits[channel]
        value = bad.channels[bone][0, channel] + np.radians(degrees)
        if value > hi:
            value = bad.channels[bone][0, channel] - np.radians(degrees)
        bad.channels[bone][0, channel] = value
        assert channel < len(dofs)
    return bad


def test_refinement_undoes_a_20_degree_perturbation(actor):
    cameras, truth, offset, masks = _scene(actor)
    assert all(m.any() for m in masks)
    bad = _perturb(actor, truth)
    bones = [b for b, _ in PERTURBED]
    before = evaluate_motions(actor.skeleton, truth, bad, bones=bones)["bone_axis_deg"]
    refiner = SilhouetteRefiner(max_nfev=25).fit(actor)
    refined, info = refiner.refine(bad, cameras, masks, offset=offset)
    after = evaluate_motions(actor.skeleton, truth, refined, bones=bones)["bone_axis_deg"]
    assert before > 8.0
    assert after < 0.5 * before, (before, after)
    assert info["cost_after"] < info["cost_before"]
    # every major bone stays near the truth (nothing is broken to fit the perturbed ones)
    assert evaluate_motions(actor.skeleton, truth, refined)["bone_axis_deg"] < 6.0
    assert concatenate_motions([refined, refined], [1, 2]).n_frames == 2


def test_a_camera_that_cuts_the_body_off_neither_pulls_the_legs_into_view_nor_loses_them(actor):
    """One camera sees only the upper half of the body (a window of its image, as footage
    with rows missing would). Beyond its border is unknown: the refinement lands where it
    lands with the whole view, and the legs it cannot see are not dragged up into it."""
    cameras, truth, offset, masks = _scene(actor)
    rows = np.nonzero(masks[0].any(axis=1))[0]
    cut_at = int(rows[0] + 0.5 * (rows[-1] - rows[0]))
    cut_cameras = [cameras[0].cropped((0, 0, cameras[0].width, cut_at)), *cameras[1:]]
    cut_masks = [masks[0][:cut_at], *masks[1:]]
    assert cut_masks[0][-1].any()  # the silhouette runs off the bottom edge
    bad = _perturb(actor, truth)
    refiner = SilhouetteRefiner(max_nfev=25).fit(actor)
    whole, _ = refiner.refine(bad, cameras, masks, offset=offset)
    cut, _ = refiner.refine(bad, cut_cameras, cut_masks, offset=offset)
    legs = ["lfemur", "ltibia", "rfemur", "rtibia"]
    for bones in (None, legs):
        error_whole = evaluate_motions(actor.skeleton, truth, whole, bones=bones)["bone_axis_deg"]
        error_cut = evaluate_motions(actor.skeleton, truth, cut, bones=bones)["bone_axis_deg"]
        assert error_cut < error_whole + 1.0, (bones, error_whole, error_cut)


def test_refinement_checks_its_input(actor):
    cameras, truth, offset, masks = _scene(actor)
    with pytest.raises(PipelineError):
        SilhouetteRefiner().refine(truth, cameras, masks)
    refiner = SilhouetteRefiner().fit(actor)
    with pytest.raises(PipelineError):
        refiner.refine(truth, cameras, masks[:2])
    with pytest.raises(PipelineError):
        refiner.refine(truth, cameras, [m[:-1] for m in masks])


def test_refine_rotations_works_in_model_bone_order_with_a_missing_view(actor, tmp_path):
    from pipeline.capture.refine_take import refine_rotations
    from pipeline.learn.training import TrainedModel, rotations_to_motion
    from pipeline.motion.kinematics import local_rotations

    cameras, truth, offset, masks = _scene(actor)
    bad = _perturb(actor, truth)
    names, local = local_rotations(actor.skeleton, bad)
    model = TrainedModel(tmp_path, None, actor.skeleton, {"bones": names[::-1]})
    rotations = local[:, ::-1]
    world = np.stack([offset, np.full(3, np.nan)])
    refiner = SilhouetteRefiner(max_nfev=25).fit(actor)
    rows = [[masks[0], None, masks[2], masks[3]], list(masks)]
    _, good = local_rotations(actor.skeleton, truth)
    starts = np.stack([good[:, ::-1], rotations])  # (frames, 1 start, bones, 3, 3)
    out, out_world, infos = refine_rotations(
        refiner, model, np.concatenate([rotations, rotations]), world, cameras, rows, start_rotations=starts
    )
    assert np.isnan(infos[1]["cost_before"]) and np.allclose(out[1], rotations[0])
    assert infos[0]["start"] == 1  # the truth offered as a start fits best
    assert np.isnan(out_world[1]).all() and np.linalg.norm(out_world[0] - offset) < 0.05
    refined = rotations_to_motion(model, out[:1], np.zeros((1, 3)), truth.frame_ids)
    bones = [b for b, _ in PERTURBED]
    before = evaluate_motions(actor.skeleton, truth, bad, bones=bones)["bone_axis_deg"]
    after = evaluate_motions(actor.skeleton, truth, refined, bones=bones)["bone_axis_deg"]
    assert after < 0.5 * before, (before, after)


def test_chain_rule_jacobian_agrees_with_numerical_differences(actor):
    """The Jacobian (distance-transform gradient · projection · skinning derivatives) against
    central differences of the residuals. The objective is only piecewise smooth (bilinear
    distance transform, nearest-point coverage), so agreement is measured as the cosine of
    the two matrices and of the predicted and actual change of the inside residuals."""
    from pipeline.capture.refine_frame import _View

    cameras, truth, offset, masks = _scene(actor)
    bad = _perturb(actor, truth, degrees=10.0)
    refiner = SilhouetteRefiner(saturation=0.0).fit(actor)
    views = [_View(c, m, refiner.n_contour) for c, m in zip(cameras, masks)]
    x = refiner._get(bad)
    steps = refiner._steps()

    def residuals(params):
        return refiner._data_terms(views, refiner._points(bad, params[None], offset)[0])

    pts = refiner._points(bad, np.vstack([x[None], x[None] + np.diag(steps)]), offset)
    r0, jac = refiner._data_terms(views, pts[0], (pts[1:] - pts[0]) / steps[:, None, None])
    eye = np.eye(len(x))
    numeric = np.stack(
        [(residuals(x + steps[j] * eye[j]) - residuals(x - steps[j] * eye[j])) / (2 * steps[j]) for j in range(len(x))],
        axis=1,
    )

    def cosine(a, b):
        return float(np.sum(a * b) / (np.linalg.norm(a) * np.linalg.norm(b)))

    assert cosine(jac, numeric) > 0.85
    n_points = len(pts[0])
    inside = np.zeros(len(r0), bool)
    start = 0
    for view in views:
        inside[start : start + n_points] = True
        start += n_points + len(view.contour)
    rng = np.random.default_rng(0)
    cosines = []
    for _ in range(6):
        delta = rng.normal(size=len(x)) * steps
        cosines.append(cosine((residuals(x + delta) - r0)[inside], (jac @ delta)[inside]))
    assert np.median(cosines) > 0.85, cosines


def test_analytic_point_derivatives_agree_with_differences_of_the_skinned_points(actor):
    """The fast refinement's forward model (pipeline/capture/posed_skin.py) poses the same
    points as skinning the channels does, and its derivatives, ball joints included, match
    central differences of those points."""
    cameras, truth, offset, masks = _scene(actor)
    refiner = SilhouetteRefiner().fit(actor)
    assert refiner.posed_ is not None and refiner.balls_
    rng = np.random.default_rng(1)
    rotation = np.array([kind == "r" for _, _, kind, _ in refiner.layout_])
    x0 = refiner._get(truth) + rng.normal(0, 0.3, len(rotation)) * rotation
    to_channels, z0 = refiner._solved_space(x0)
    frame = refiner.posed_.frame(refiner._motion(truth, x0[None]), x0)
    z = z0 + rng.normal(0, 0.2, len(z0)) * rotation
    points, derivatives = frame.points(z, offset)
    derivatives = derivatives.transpose(1, 2, 0)  # (P, n, 3)
    assert np.abs(points - refiner._points(truth, to_channels(z[None]), offset)[0]).max() < 1e-6  # a micrometre
    h, eye = 1e-5, np.eye(len(z))
    numeric = np.stack(
        [
            (
                refiner._points(truth, to_channels((z + h * eye[k])[None]), offset)[0]
                - refiner._points(truth, to_channels((z - h * eye[k])[None]), offset)[0]
            )
            / (2 * h)
            for k in range(len(z))
        ],
        axis=1,
    )  # (P, n, 3)
    assert np.abs(derivatives - numeric).max() < 1e-6 * max(1.0, np.abs(numeric).max())
    assert np.abs(numeric).max() > 0.1  # the parameters do move the points


def test_the_small_solver_finds_a_bounded_least_squares_minimum():
    """Bounded Levenberg–Marquardt against scipy's trust-region solver on a curved problem
    whose minimum lies on a bound."""
    from scipy.optimize import least_squares

    from pipeline.capture.damped_least_squares import solve_bounded

    def residuals(x):
        return np.array([10 * (x[1] - x[0] ** 2), 1 - x[0], 0.5 * (x[2] - 3.0)])

    def fun(x):
        jac = np.array([[-20 * x[0], 10.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])
        return residuals(x), jac

    lower, upper = np.array([-2.0, -1.0, -5.0]), np.array([2.0, 0.5, 1.0])  # x2 wants 3, held at 1
    x, cost, nfev = solve_bounded(fun, [-1.2, 0.4, 0.0], lower, upper, np.ones(3), max_nfev=200, ftol=1e-12)
    ref = least_squares(residuals, [-1.2, 0.4, 0.0], bounds=(lower, upper), xtol=1e-12, ftol=1e-12)
    assert np.allclose(x, ref.x, atol=1e-4), (x, ref.x)
    assert abs(cost - ref.cost) < 1e-6 and x[2] == 1.0 and nfev <= 200


def test_the_small_solver_makes_a_deferred_jacobian_only_for_the_steps_it_takes():
    """Given the Jacobian as a function, the solver takes the same steps and calls it only
    at the points it moves to (the rejected trials and the last point need no Jacobian)."""
    from pipeline.capture.damped_least_squares import BoundedLM

    def residuals(x):
        return np.array([10 * (x[1] - x[0] ** 2), 1 - x[0], 0.5 * (x[2] - 3.0)])

    def jacobian(x):
        return np.array([[-20 * x[0], 10.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 0.5]])

    made = []

    def deferred(x):
        def make():
            made.append(x.copy())
            return jacobian(x)

        return residuals(x), make

    bounds = np.array([-2.0, -1.0, -5.0]), np.array([2.0, 0.5, 1.0])
    now = BoundedLM(lambda x: (residuals(x), jacobian(x)), [-1.2, 0.4, 0.0], *bounds, np.ones(3)).run(60)
    later = BoundedLM(deferred, [-1.2, 0.4, 0.0], *bounds, np.ones(3)).run(60)
    assert np.array_equal(now.x, later.x) and now.nfev == later.nfev and now.cost == later.cost
    assert 0 < len(made) < later.nfev


def test_fast_and_legacy_refinement_agree_on_ten_frames(actor):
    """``--refine-impl fast`` (exact derivatives, the small solver) and ``legacy`` (one-sided
    differences, scipy's least_squares) refine ten perturbed frames (1/8 scale: at 1/16 the
    silhouettes are too coarse to tell nearby minima apart) to poses within 0.5° of each
    other on average, and both undo the perturbation."""
    gaps, before, after = [], [], []
    fast = SilhouetteRefiner(impl="fast").fit(actor)
    legacy = SilhouetteRefiner(impl="legacy").fit(actor)
    assert legacy.posed_ is None
    for frame in range(20, 120, 10):
        cameras, truth, offset, masks = _scene(actor, frame=frame, scale=1 / 8)
        bad = _perturb(actor, truth)
        a, _ = fast.refine(bad, cameras, masks, offset=offset)
        b, _ = legacy.refine(bad, cameras, masks, offset=offset)
        gaps.append(evaluate_motions(actor.skeleton, b, a)["bone_axis_deg"])
        before.append(evaluate_motions(actor.skeleton, truth, bad)["bone_axis_deg"])
        after.append(evaluate_motions(actor.skeleton, truth, a)["bone_axis_deg"])
    assert np.mean(gaps) <= 0.5, gaps
    assert np.mean(after) < 0.6 * np.mean(before), (before, after)


class _ThreeFrames:
    """Three frames of the same scene whose estimates are the truth or 70° off, the model
    view the refinement reads, and each frame's bone-axis error of an answer."""

    def __init__(self, actor, tmp_path, pattern):
        from pipeline.learn.training import TrainedModel
        from pipeline.motion.kinematics import local_rotations

        self.actor = actor
        self.cameras, self.truth, offset, masks = _scene(actor)
        names, good = local_rotations(actor.skeleton, self.truth)
        _, far = local_rotations(actor.skeleton, _perturb(actor, self.truth, degrees=70.0))
        self.model = TrainedModel(tmp_path, None, actor.skeleton, {"bones": names})
        self.rotations = np.concatenate([good if p == "good" else far for p in pattern])
        self.world = np.repeat(offset[None], 3, axis=0)
        self.rows = [list(masks)] * 3
        self.refiner = SilhouetteRefiner(max_nfev=10).fit(actor)

    def errors(self, out):
        from pipeline.learn.training import rotations_to_motion

        motion = rotations_to_motion(self.model, out, np.zeros((3, 3)), [1, 2, 3])
        return [
            evaluate_motions(
                self.actor.skeleton,
                self.truth,
                type(self.truth)(self.truth.frame_ids.copy(), {k: v[f : f + 1] for k, v in motion.channels.items()}),
            )["bone_axis_deg"]
            for f in range(3)
        ]


def test_tracking_carries_a_good_pose_into_frames_with_a_bad_estimate(actor, tmp_path):
    """Three frames: the first estimate is the truth, the next two are far off. With
    ``track`` each frame also starts from the previous answer and stays on the person."""
    from pipeline.capture.refine_take import refine_rotations

    case = _ThreeFrames(actor, tmp_path, ("good", "far", "far"))
    errors = {}
    for track in (False, True):
        out, _, infos = refine_rotations(
            case.refiner, case.model, case.rotations, case.world, case.cameras, case.rows, track=track
        )
        errors[track] = case.errors(out)
        if track:
            assert [i["start"] for i in infos[1:]] == [1, 1]  # the previous answer won
    # the estimate's (weak) prior still pulls a little towards the 70°-off estimate
    assert max(errors[True]) < 8.0, errors
    assert min(errors[False][1:]) > 3 * max(errors[True][1:]), errors


def test_a_backward_pass_repairs_the_frames_before_a_good_one(actor, tmp_path):
    """Frames [far, far, truth]: one forward pass cannot help the first two (nothing good
    precedes them); the backward second pass hands the third frame's pose back to them."""
    from pipeline.capture.refine_take import refine_sequence

    case = _ThreeFrames(actor, tmp_path, ("far", "far", "good"))
    args = (case.refiner, case.model, case.rotations, case.world, case.cameras, case.rows)
    one = case.errors(refine_sequence(*args, passes=1)[0])
    two, _, infos = refine_sequence(*args, passes=2)
    two = case.errors(two)
    assert max(two) < 8.0, (one, two)
    assert min(one[:2]) > 3 * max(two), (one, two)
    assert len(infos) == 3
    with pytest.raises(PipelineError):
        refine_sequence(*args, passes=0)


def test_farthest_point_sampling_keeps_the_rare_configurations():
    from pipeline.capture.refine_frame import _farthest_points

    rng = np.random.default_rng(0)
    common = rng.normal(0.0, 0.05, size=(200, 3))
    rare = np.array([[2.0, 0.0, 0.0], [0.0, -2.0, 0.0]])
    values = np.concatenate([common, rare, [[np.pi - 0.01, 0.0, 0.0]]])
    chosen = _farthest_points(values, 4)
    assert len(set(chosen.tolist())) == 4
    assert {200, 201, 202} <= set(chosen.tolist())
    # angles wrap: -π + 0.01 is next to π - 0.01, so only one of the two is picked
    wrapped = np.concatenate([values, [[-np.pi + 0.01, 0.0, 0.0]]])
    assert len({202, 203} & set(_farthest_points(wrapped, 4).tolist())) == 1
    assert len(_farthest_points(values[:3], 10)) == 3


LIMBS_ELSEWHERE = ["lhumerus", "lradius", "rfemur", "rtibia"]


def _limbs_elsewhere(actor, truth):
    """Candidate poses (walk frames away from frame 60's neighbourhood) and ``truth`` with
    the left arm and right leg in another configuration, not a small error."""
    skel, walk = load_motion(WALK)
    frames = [f for f in range(0, walk.n_frames, 3) if abs(f - 60) > 12]
    pool = actor.motion_for(walk.select(frames), skel)
    bad = truth.select([0])
    bad.channels["lhumerus"][0, 0] -= np.radians(80)
    bad.channels["lradius"][0, 0] = np.radians(100)
    bad.channels["rfemur"][0, 0] -= np.radians(60)
    bad.channels["rtibia"][0, 0] = np.radians(90)
    return pool, bad


def test_limb_search_puts_back_a_limb_the_local_solve_cannot_reach(actor):
    """The left arm and right leg of the estimate are far off (another configuration, not a
    small error): the local solve alone stays in that basin; searching each limb over the
    configurations of other walk frames (frame 60's neighbourhood left out) finds it."""
    from pipeline.capture.refine_frame import _View

    cameras, truth, offset, masks = _scene(actor)
    pool, bad = _limbs_elsewhere(actor, truth)
    bones = LIMBS_ELSEWHERE
    before = evaluate_motions(actor.skeleton, truth, bad, bones=bones)["bone_axis_deg"]
    errors = {}
    for k in (0, 60):
        refiner = SilhouetteRefiner(max_nfev=15, part_candidates=k).fit(actor, pool)
        assert len(refiner.parts_) == (4 if k else 0)
        refined, _ = refiner.refine(bad, cameras, masks, offset=offset)
        errors[k] = evaluate_motions(actor.skeleton, truth, refined, bones=bones)["bone_axis_deg"]
    assert before > 40.0
    assert errors[60] < 10.0, (before, errors)
    assert errors[0] > 2 * errors[60], (before, errors)
    # the search scores only a limb's own points; its choice never raises the whole cost
    views = [_View(c, m, refiner.n_contour) for c, m in zip(cameras, masks)]
    x = refiner._get(bad)
    lo = np.array([b[0] for *_, b in refiner.layout_])
    hi = np.array([b[1] for *_, b in refiner.layout_])
    searched = refiner._search_limbs(bad, x, views, offset, lo, hi)

    def cost(params):
        return float(np.sum(refiner._data_terms(views, refiner._points(bad, params[None], offset)[0]) ** 2))

    assert cost(searched) < 0.5 * cost(x)


def test_the_tracked_answer_s_limbs_are_searched_as_the_estimate_s_are(actor):
    """Tracking: the frame before's answer carries the left arm and right leg into another
    configuration, and the estimate is turned a quarter round about the vertical, so that
    the answer is the start that wins. Its limbs are searched too, and put back; unsearched
    they stay in the wrong basin."""
    cameras, truth, offset, masks = _scene(actor)
    pool, previous = _limbs_elsewhere(actor, truth)
    estimate = truth.select([0])
    estimate.channels["root"][0, actor.skeleton.root.order.index("ry")] += np.radians(90)
    bones = LIMBS_ELSEWHERE
    errors, starts = {}, {}
    for searched in (True, False):
        refiner = SilhouetteRefiner(max_nfev=15, part_candidates=60, search_previous=searched).fit(actor, pool)
        refined, info = refiner.refine(estimate, cameras, masks, offset=offset, previous=previous)
        errors[searched] = evaluate_motions(actor.skeleton, truth, refined, bones=bones)["bone_axis_deg"]
        starts[searched] = info["start"]
    assert starts[True] == 1  # the tracked answer won
    assert errors[True] < 10.0, errors
    assert errors[False] > 2 * errors[True], errors


def test_channels_the_training_poses_never_move_are_held(actor):
    """CMU's clavicles read 0 in every frame. Fitted with such poses, the refiner leaves those
    channels out of the solve and sets them to the poses' value, whatever the estimate
    says; every channel the poses do move stays free. Without poses, or with the hold
    off, the clavicle is solved like the rest."""
    cameras, truth, offset, masks = _scene(actor)
    skel, walk = load_motion(WALK)
    pool = actor.motion_for(walk.select(list(range(0, walk.n_frames, 5))), skel)
    assert np.ptp(pool.channels["lclavicle"], axis=0).max() < 1e-6
    bad = truth.select([0])
    bad.channels["lclavicle"][0] += np.radians(15.0)
    bad.channels["lhumerus"][0, 0] -= np.radians(20.0)
    held = SilhouetteRefiner(max_nfev=10, part_candidates=0).fit(actor, pool)
    assert {("lclavicle", 0), ("lclavicle", 1), ("rclavicle", 0), ("rclavicle", 1)} <= set(held.held_)
    assert not {b for b, _ in held.held_} & {"lhumerus", "lradius", "rfemur", "rtibia", "lowerback"}
    assert all(b not in ("lclavicle", "rclavicle") for b, *_ in held.layout_)
    refined, _ = held.refine(bad, cameras, masks, offset=offset)
    assert np.allclose(refined.channels["lclavicle"][0], pool.channels["lclavicle"][0])
    assert abs(refined.channels["lhumerus"][0, 0] - bad.channels["lhumerus"][0, 0]) > np.radians(5.0)
    for free in (
        SilhouetteRefiner(max_nfev=10, part_candidates=0, hold_spread_deg=0.0).fit(actor, pool),
        SilhouetteRefiner(max_nfev=10).fit(actor),
    ):
        assert free.held_ == {} and any(b == "lclavicle" for b, *_ in free.layout_)
        refined, _ = free.refine(bad, cameras, masks, offset=offset)
        assert not np.allclose(refined.channels["lclavicle"][0], pool.channels["lclavicle"][0], atol=1e-3)


def test_the_spine_twists_only_as_far_as_the_template_allows(actor):
    """The turn of lowerback, upperback and thorax about their own bones adds up along the
    spine, and silhouettes barely see it: those channels keep the ASF's limits, every other
    keeps the widened ones. A segment whose frame is turned so that its bone lies along
    its local z has rz as its twist."""
    import copy

    from pipeline.capture.refine_frame import spine_twists

    skel = actor.skeleton
    twists = spine_twists(skel)
    named = {(b, skel.bones[b].dofs[i]) for b, i in twists}
    assert named == {("lowerback", "ry"), ("upperback", "ry"), ("thorax", "ry")}
    bounds = {(s, i): b for s, i, _, b in SilhouetteRefiner(part_candidates=0).fit(actor).layout_}
    margin = np.radians(20.0)
    for (bone, i), (lo, hi) in bounds.items():
        if bone == "root":
            continue
        limit = skel.bones[bone].limits[i]
        pad = 0.0 if (bone, i) in twists else margin
        assert np.allclose((lo, hi), (limit[0] - pad, limit[1] + pad)), (bone, i)
    loose_refiner = SilhouetteRefiner(part_candidates=0, spine_twist_margin_deg=20.0).fit(actor)
    loose = {(s, i): b for s, i, _, b in loose_refiner.layout_}
    ry = skel.bones["thorax"].dofs.index("ry")
    assert np.allclose(loose[("thorax", ry)], np.array(skel.bones["thorax"].limits[ry]) + [-margin, margin])

    turned = copy.deepcopy(skel)
    up = np.asarray(turned.bones["lowerback"].direction, dtype=float)
    assert up[1] > 0.9  # the frame below turns local z onto +y
    turned.bones["lowerback"].axis = np.radians([-90.0, 0.0, 0.0])
    found = {turned.bones[b].dofs[i] for b, i in spine_twists(turned) if b == "lowerback"}
    assert found == {"rz"}


def test_a_ball_joint_is_solved_beyond_its_euler_limits(actor):
    """The left arm raised sideways and up: (165°, 0°, 135°) in lhumerus's rx ry rz, outside
    CMU's limits box widened by 20° whichever of the two Euler triples names the rotation.
    Started 20° away, the rotation-vector solve brings the arm back; solved as bounded
    channels, the arm cannot get there."""
    from pipeline.core.rotations import axis_rotation, euler_to_matrix, matrix_to_euler

    cameras, truth, offset, masks = _scene(actor, {"lhumerus": (165.0, 0.0, 135.0)})
    bad = truth.select([0])
    m = euler_to_matrix(bad.channels["lhumerus"][0], "XYZ") @ axis_rotation("x", np.radians(20.0))
    bad.channels["lhumerus"][0] = matrix_to_euler(m, "XYZ")
    arm = ["lhumerus"]
    before = evaluate_motions(actor.skeleton, truth, bad, bones=arm)["bone_axis_deg"]
    errors = {}
    for ball in (True, False):
        refiner = SilhouetteRefiner(max_nfev=25, part_candidates=0, ball_joints=ball).fit(actor)
        segments = {refiner.layout_[cols[0]][0] for cols, _ in refiner.balls_}
        assert bool(segments) == ball
        if ball:
            assert {"root", "lhumerus", "rhumerus", "lfemur", "rfemur"} == segments
            # the spine's limits keep it far from locking; the rest have fewer than 3 DOFs
        refined, _ = refiner.refine(bad, cameras, masks, offset=offset)
        errors[ball] = evaluate_motions(actor.skeleton, truth, refined, bones=arm)["bone_axis_deg"]
    assert before > 10.0
    # at 1/16 scale even a start at the truth settles 2–5° away from it
    assert errors[True] < 6.0 and errors[False] > 20.0, (before, errors)


def test_a_body_turned_about_its_root_is_turned_back(actor):
    """The estimate faces the wrong way (turned 180° about the vertical, then 30° more) or
    lies on its side: the silhouettes are much alike and the local solve stays turned;
    the orientation search offers the turned-back body as a start of its own."""
    from pipeline.capture.refine_frame import _TURNS
    from pipeline.core.rotations import axis_rotation

    cameras, truth, offset, masks = _scene(actor)
    assert len(_TURNS) == 47 and np.allclose(np.linalg.det(_TURNS), 1.0)
    for turn in (axis_rotation("y", np.radians(210.0)), axis_rotation("x", np.radians(90.0))):
        errors, infos = {}, {}
        for search in (False, True):
            refiner = SilhouetteRefiner(max_nfev=15, search_orientation=search).fit(actor)
            bad = refiner._motion(truth, refiner._turned(refiner._get(truth), turn[None]))
            bad.frame_ids = truth.frame_ids.copy()
            before = evaluate_motions(actor.skeleton, truth, bad)["bone_axis_deg"]
            refined, infos[search] = refiner.refine(bad, cameras, masks, offset=offset)
            errors[search] = evaluate_motions(actor.skeleton, truth, refined)["bone_axis_deg"]
        assert before > 40.0
        assert errors[True] < 6.0 and infos[True]["turned"], (before, errors)
        assert errors[False] > 3 * errors[True], (before, errors)


def _turning_scene(actor, tmp_path, yaws_deg, estimates, axis="y"):
    """A standing pose turned about the vertical by ``yaws_deg`` in successive frames and
    rendered per frame (``axis="x"``: about the body's own left-right axis instead, a
    flip); the estimates are "good" (the truth) or "half" (the truth facing the other
    way). Returns (refiner, model, rotations, world, cameras, rows, errors)."""
    from pipeline.core.rotations import axis_rotation
    from pipeline.learn.training import TrainedModel, rotations_to_motion
    from pipeline.motion.kinematics import local_rotations

    cameras, truth, offset, _ = _scene(actor)
    refiner = SilhouetteRefiner(max_nfev=10).fit(actor)
    x = refiner._get(truth)
    own = local_rotations(actor.skeleton, truth)[1][0][0] if axis == "x" else np.eye(3)
    frames = [
        refiner._motion(truth, refiner._turned(x, (own @ axis_rotation(axis, np.radians(y)) @ own.T)[None]))
        for y in yaws_deg
    ]
    renderer = RasterRenderer(cameras)
    rows = []
    for m in frames:
        _, rot, org = bone_frames(actor.skeleton, m)
        rows.append(
            list(
                renderer.render(
                    actor.skin.deform(rot, org, transform=ASF_TO_WORLD, offsets=offset[None])[0], actor.faces
                )
            )
        )
    names, _ = local_rotations(actor.skeleton, truth)
    model = TrainedModel(tmp_path, None, actor.skeleton, {"bones": names})
    half = axis_rotation("y", np.pi)
    rotations = []
    for m, e in zip(frames, estimates):
        r = local_rotations(actor.skeleton, m)[1][0]
        if e == "half":
            r[0] = half @ r[0]
        rotations.append(r)
    world = np.repeat(offset[None], len(frames), axis=0)

    def errors(out):
        motion = rotations_to_motion(model, out, np.zeros((len(out), 3)), np.arange(1, len(out) + 1))
        return [
            evaluate_motions(
                actor.skeleton,
                frames[f],
                type(truth)(frames[f].frame_ids.copy(), {k: v[f : f + 1] for k, v in motion.channels.items()}),
            )["bone_axis_deg"]
            for f in range(len(out))
        ]

    return refiner, model, np.array(rotations), world, cameras, rows, errors


def test_a_run_of_frames_facing_the_wrong_way_is_turned_round(actor, tmp_path):
    """A performer standing still whose estimates all face the other way: each frame's local
    solve keeps the wrong heading and tracking carries it on. The second, reversed track
    fits every frame of the run better, so after ``heading_window`` frames it takes over,
    those frames included."""
    from pipeline.capture.refine_take import refine_rotations

    n = 6
    refiner, model, rotations, world, cameras, rows, errors = _turning_scene(actor, tmp_path, [0.0] * n, ["half"] * n)
    results = {}
    for window in (0, 4):
        refiner.heading_window = window
        out, _, infos = refine_rotations(refiner, model, rotations, world, cameras, rows, track=True)
        results[window] = errors(out)
    assert [i["reversed"] for i in infos] == [True] * 4 + [False] * 2, infos
    assert max(results[4]) < 6.0, results
    assert min(results[0]) > 5 * max(results[4]), results


def test_tracking_follows_a_spin_by_carrying_its_velocity_on(actor, tmp_path):
    """The body spins 45° about the vertical between frames; the first two estimates are right,
    the later ones face the first frame's way. The last answer alone is 45° behind each
    frame; carried on at the same speed it lands on the frame. The tumble is off, so only
    the carried-on start can follow."""
    from pipeline.capture.refine_take import refine_rotations

    yaws = [0.0, 45.0, 90.0, 135.0, 180.0]
    refiner, model, rotations, world, cameras, rows, errors = _turning_scene(
        actor, tmp_path, yaws, ["good"] * len(yaws)
    )
    rotations[2:] = rotations[0]
    refiner.heading_window = 0
    refiner.tumble_deg = 0.0
    results = {}
    for extrapolate in (False, True):
        out, _, _ = refine_rotations(
            refiner, model, rotations, world, cameras, rows, track=True, extrapolate=extrapolate
        )
        results[extrapolate] = errors(out)
    assert max(results[True]) < 6.0, results
    assert max(results[False][2:]) > 3 * max(results[True][2:]), results


def _track_a_flip(actor, tmp_path, variants):
    """The body pitching 40° a frame about its own left-right axis, every estimate but the
    first upright, tracked (no second track, no velocity start) once per refiner setting in
    ``variants`` ({key: {attribute: value}}). Returns per key the per-frame errors and the
    frames' ``tumbled`` flags."""
    from pipeline.capture.refine_take import refine_rotations

    pitches = [0.0, 40.0, 80.0, 120.0]
    refiner, model, rotations, world, cameras, rows, errors = _turning_scene(
        actor, tmp_path, pitches, ["good"] * len(pitches), axis="x"
    )
    rotations[1:] = rotations[0]
    refiner.heading_window = 0
    results, flags = {}, {}
    for key, settings in variants.items():
        for name, value in settings.items():
            setattr(refiner, name, value)
        out, _, infos = refine_rotations(refiner, model, rotations, world, cameras, rows, track=True, extrapolate=False)
        results[key], flags[key] = errors(out), [i["tumbled"] for i in infos]
    return results, flags


def test_tracking_follows_a_flip_by_turning_the_last_answer_over(actor, tmp_path):
    """The body turns 40° a frame about its own left-right axis, as in a flip, and every
    estimate but the first stands upright. Solved from the last answer, each frame stays
    further behind and fits worse until the track is lost; turned by ±45° about each of
    the body's axes, the last answer lands near the frame. Velocity is not carried on here,
    so only the tumble can follow."""
    results, flags = _track_a_flip(
        actor,
        tmp_path,
        {0.0: {"tumble_ratio": 0.0, "tumble_typical": 0.0}, 2.0: {"tumble_ratio": 2.0, "tumble_deg": 45.0}},
    )
    assert flags[2.0] == [False, True, True, True], (flags, results)
    assert not any(flags[0.0])
    assert max(results[2.0]) < 6.0, results
    # without it the track falls further behind every frame
    assert results[0.0][-1] > max(25.0, 3 * max(results[2.0])), results


def test_a_track_that_fits_badly_is_tumbled_however_slowly_it_got_there(actor, tmp_path):
    """The flip of the test above, with the frame-to-frame gate out of reach (a track lost
    over several frames, its cost rising less than twice per frame): the absolute gate
    ``tumble_cost`` still tumbles every badly fitted frame, here with two angles (±20°,
    ±40°: 12 starts)."""
    both = {"tumble_ratio": 1e9, "tumble_typical": 0.0, "tumble_deg": [20.0, 40.0]}
    results, flags = _track_a_flip(
        actor, tmp_path, {np.inf: {**both, "tumble_cost": np.inf}, 0.5: {**both, "tumble_cost": 0.5}}
    )
    assert not any(flags[np.inf])
    assert flags[0.5][1:] == [True, True, True], (flags, results)
    assert max(results[0.5]) < 6.0, results
    assert results[np.inf][-1] > max(25.0, 3 * max(results[0.5])), results


def test_the_tumble_gate_follows_a_track_lost_slowly_and_spares_a_take_that_fits_alike():
    """The gate on the costs alone. Backflip's take-off (costs from the bench's take) rises
    less than twice a frame after frames costing 0.85: only the first rise passes the
    frame-to-frame gate, the take's median catches the rest. A take costing 3–4 throughout
    (pirouette's level, its true poses no lower) is never tumbled."""
    from pipeline.capture.refine_frame import SilhouetteRefiner
    from pipeline.capture.refine_take import _tumble_due

    def gated(refiner, costs):
        return [_tumble_due(refiner, c, costs[:k]) for k, c in enumerate(costs)]

    flip = [0.85] * 10 + [1.3, 4.1, 5.6, 9.0]
    plateau = [3.4, 3.6, 3.2, 3.8, 4.1, 3.5, 4.3, 3.9]
    both, frame_only = SilhouetteRefiner(), SilhouetteRefiner(tumble_typical=0.0)
    assert gated(both, flip) == [False] * 11 + [True] * 3
    assert gated(frame_only, flip) == [False] * 11 + [True, False, False]
    assert not any(gated(both, plateau))
    assert not any(gated(SilhouetteRefiner(tumble_deg=0.0), flip))
    assert gated(SilhouetteRefiner(tumble_ratio=0.0, tumble_typical=0.0, tumble_cost=3.0), plateau) == [False] + [
        True,
        True,
        True,
        True,
        True,
        True,
        True,
    ]


def test_a_start_posed_otherwise_is_placed_at_the_silhouettes(actor):
    """The body is upside down (turned 180° about its own left-right axis, about the
    pelvis); the estimate stands upright, its root placed so that its body sits where the
    silhouettes are, as the root tracker places a pose. The right pose is offered as a start
    at that root: there its body hangs on the wrong side of the pelvis, about 18 cm off, and
    the solve does not bring it back; placed by the root tracker for its own pose first, it
    does."""
    from pipeline.core.rotations import axis_rotation
    from pipeline.motion.kinematics import local_rotations

    cameras, truth, offset, _ = _scene(actor)
    refiner = SilhouetteRefiner(max_nfev=15, part_candidates=0).fit(actor)
    own = local_rotations(actor.skeleton, truth)[1][0][0]
    x_up = refiner._get(truth)
    x_down = refiner._turned(x_up, (own @ axis_rotation("x", np.pi) @ own.T)[None])[0]
    down = refiner._motion(truth, x_down[None])
    _, rot, org = bone_frames(actor.skeleton, down)
    masks = RasterRenderer(cameras).render(
        actor.skin.deform(rot, org, transform=ASF_TO_WORLD, offsets=offset[None])[0], actor.faces
    )
    x_est = refiner._placed(truth, [x_down, x_up], offset, cameras, masks)[1]  # upright, placed by the tracker
    root = [k for k, (s, _, kind, _) in enumerate(refiner.layout_) if s == "root" and kind == "t"]
    x_start = x_down.copy()
    x_start[root] = x_est[root]
    centres = refiner._points(truth, np.stack([x_down, x_start]), offset).mean(axis=1)
    moved = np.linalg.norm(centres[1] - centres[0])
    assert moved > 0.12, moved
    placed = refiner._placed(truth, [x_est, x_start], offset, cameras, masks)[1]
    off = refiner._points(truth, np.stack([placed, x_down]), offset).mean(axis=1)
    assert np.linalg.norm(off[0] - off[1]) < 0.05, off  # the tracker puts it back within 5 cm
    estimate, start = refiner._motion(truth, x_est[None]), refiner._motion(truth, x_start[None])
    errors = {}
    for place in (False, True):
        refiner.place_starts = place
        refined, info = refiner.refine(estimate, cameras, masks, offset=offset, starts=[start])
        errors[place] = evaluate_motions(actor.skeleton, down, refined)["bone_axis_deg"]
    assert errors[True] < 6.0 and info["start"] == 1, errors
    assert errors[False] > 3 * errors[True], errors


def test_a_segment_that_starts_facing_the_wrong_way_is_carried_round_from_the_one_before(actor, tmp_path):
    """A performer standing still, the take refined in two segments. The estimates face the
    other way from frame 3 on: the first segment's track carries its right heading through
    them, but the second starts afresh (its warm-up, frames 4 and 5, included) and keeps the
    wrong one. Where the two answer their shared frames differently, the second is refined
    again from the first's answers; it fits better, so it is kept, and the seam is recorded."""
    from pipeline.capture.parallel_refinement import ParallelRefinement, segment_ends

    n = 10
    assert segment_ends(n, 4, 2) == [6, 10]
    estimates = ["right"] * 3 + ["half"] * (n - 3)
    refiner, model, rotations, world, cameras, rows, errors = _turning_scene(actor, tmp_path, [0.0] * n, estimates)
    refiner.heading_window = 0  # the reversed-heading track would turn a whole segment round itself
    with ParallelRefinement(refiner, model, cameras, 1, 1, total=n, longest=4, overlap=2) as parallel:
        parallel.add(rotations, world, rows)
        out, _ = parallel.finish()
        seams = parallel.seams
    assert max(errors(out)) < 6.0, errors(out)
    assert len(seams) == 1 and seams[0]["frame"] == 6 and seams[0]["disagreement_deg"] > 90, seams
    assert seams[0]["kept"] == "later", seams
    assert seams[0]["costs"]["later"] < seams[0]["costs"]["both as refined"], seams


def test_a_segment_that_ends_facing_the_wrong_way_is_carried_round_from_the_one_after(actor, tmp_path):
    """The estimates face the other way up to frame 5 and the right way after. The second
    segment's backward pass carries the right heading back through its warm-up (frames 4
    and 5); the first segment has nothing right to carry. Refined again backwards from the
    second's answers, the first fits better and is kept."""
    from pipeline.capture.parallel_refinement import ParallelRefinement

    n = 10
    estimates = ["half"] * 6 + ["right"] * (n - 6)
    refiner, model, rotations, world, cameras, rows, errors = _turning_scene(actor, tmp_path, [0.0] * n, estimates)
    refiner.heading_window = 0
    with ParallelRefinement(refiner, model, cameras, 2, 1, total=n, longest=4, overlap=2) as parallel:
        parallel.add(rotations, world, rows)
        out, _ = parallel.finish()
        seams = parallel.seams
    assert max(errors(out)) < 6.0, errors(out)
    assert len(seams) == 1 and seams[0]["kept"] == "earlier", seams
