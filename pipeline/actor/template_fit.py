"""An actor skeleton from joint positions: the template's hierarchy, DOFs, axes and rest
directions kept, bone lengths fitted, plus a one-frame bind motion whose FK lands on the
joints (see :func:`fit_skeleton`)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from ..core import PipelineError, angle_between, euler_to_matrix, matrix_to_euler
from ..motion import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton, axis_matrix, forward_kinematics, rest_motion

REQUIRED_BONES = ("lfemur", "ltibia", "rfemur", "rtibia", "lhumerus", "lradius", "rhumerus", "rradius")
TWIST_COST = 0.05  # radians of child residual one radian of extra twist is worth


@dataclass
class FitResult:
    skeleton: Skeleton
    bind: Motion
    targets: dict  # bone name → end position (metres, canonical)
    residuals: dict = field(default_factory=dict)  # bone → {"deg", "mm"} its DOFs could not reach


def _path_to(skeleton: Skeleton, name: str) -> list[str]:
    parents = skeleton.parents
    path = [name]
    while path[-1] in parents and parents[path[-1]] != "root":
        path.append(parents[path[-1]])
    return path[::-1]


def _longest_chain(skeleton: Skeleton, start: str) -> list[str]:
    """Bones below ``start`` along the longest (by template length) path to a leaf."""
    kids = skeleton.children.get(start, [])
    if not kids:
        return []
    best = []
    best_len = -1.0
    for kid in kids:
        chain = [kid] + _longest_chain(skeleton, kid)
        length = sum(skeleton.bones[b].length for b in chain)
        if length > best_len:
            best, best_len = chain, length
    return best


def _split_chain(skeleton, chain, start, end, targets):
    """Place the ends of ``chain`` on the segment start→end in template length proportions."""
    lengths = np.array([skeleton.bones[b].length for b in chain], dtype=float)
    total = lengths.sum()
    if total <= 0:
        lengths = np.ones(len(chain))
        total = len(chain)
    cum = np.cumsum(lengths) / total
    for b, t in zip(chain, cum):
        targets[b] = start + t * (end - start)


def check_template(template: Skeleton) -> None:
    missing = [b for b in REQUIRED_BONES if b not in template.bones]
    if missing:
        raise PipelineError(
            f"template ASF {template.source or template.name}: missing bone(s) "
            f"{', '.join(missing)} that the fitter places (CMU names are expected)"
        )
    parents = template.parents
    for femur in ("lfemur", "rfemur"):
        if parents[femur] == "root":
            raise PipelineError(
                f"template ASF: {femur} hangs from the root directly; the fitter "
                "needs a hip bone between them (like CMU's lhipjoint)"
            )
    if parents["lfemur"] == parents["rfemur"]:
        raise PipelineError("template ASF: both femurs hang from the same bone; the fitter needs one hip bone per side")
    for humerus in ("lhumerus", "rhumerus"):
        if parents[humerus] == "root":
            raise PipelineError(f"template ASF: {humerus} hangs from the root directly")
    chest_l = parents[parents["lhumerus"]]
    chest_r = parents[parents["rhumerus"]]
    if chest_l != chest_r or chest_l == "root":
        raise PipelineError("template ASF: the two clavicles must hang from one chest bone")
    if (
        parents["ltibia"] != "lfemur"
        or parents["rtibia"] != "rfemur"
        or parents["lradius"] != "lhumerus"
        or parents["rradius"] != "rhumerus"
    ):
        raise PipelineError("template ASF: tibia must hang from femur and radius from humerus")


def template_height(template: Skeleton) -> float:
    """Standing height (metres) of the template's rest skeleton, feet to crown."""
    pose = forward_kinematics(template, rest_motion(template))
    ys = np.concatenate([pose.starts[0, :, 1], pose.ends[0, :, 1]])
    return float(ys.max() - ys.min())


def skeleton_targets(template: Skeleton, joints: dict, spine_curve=None) -> tuple[np.ndarray, dict]:
    """Root position and the end position of every template bone placed from ``joints``.

    ``spine_curve`` (k, 2) gives the spine's depth (z) by height (y), from the hips up."""
    check_template(template)
    parents = template.parents
    rest = forward_kinematics(template, rest_motion(template))
    index = {n: j for j, n in enumerate(rest.names)}
    hips_mid = 0.5 * (joints["lhip"] + joints["rhip"])
    neck = joints["neck"]
    t_hip = 0.5 * (rest.ends[0, index[parents["lfemur"]]] + rest.ends[0, index[parents["rfemur"]]])
    chest = parents[parents["lhumerus"]]
    t_neck = rest.ends[0, index[chest]]
    t_root = rest.starts[0, 0]
    frac = (t_root[1] - t_hip[1]) / max(t_neck[1] - t_hip[1], 1e-9)
    root = hips_mid + np.clip(frac, 0.0, 0.5) * np.array([0.0, neck[1] - hips_mid[1], 0.0])
    targets: dict[str, np.ndarray] = {}
    for s in "lr":
        targets[parents[f"{s}femur"]] = joints[f"{s}hip"]
        targets[f"{s}femur"] = joints[f"{s}knee"]
        targets[f"{s}tibia"] = joints[f"{s}ankle"]
        foot = _longest_chain(template, f"{s}tibia")
        if foot:
            targets[foot[0]] = joints[f"{s}ball"]
            if len(foot) > 1:
                _split_chain(template, foot[1:], joints[f"{s}ball"], joints[f"{s}toe"], targets)
        targets[parents[f"{s}humerus"]] = joints[f"{s}shoulder"]
        targets[f"{s}humerus"] = joints[f"{s}elbow"]
        targets[f"{s}radius"] = joints[f"{s}wrist"]
        hand = _longest_chain(template, f"{s}radius")
        if hand:
            _split_chain(template, hand, joints[f"{s}wrist"], joints[f"{s}fingertip"], targets)
    spine = _path_to(template, chest)  # root's child … chest
    curve = spine_curve
    if curve is not None and len(curve) >= 2:
        root[2] = np.interp(root[1], curve[:, 0], curve[:, 1])
    lengths = np.array([template.bones[b].length for b in spine], dtype=float)
    cum = np.cumsum(lengths) / max(lengths.sum(), 1e-12)
    for b, t in zip(spine[:-1], cum[:-1]):
        p = root + t * (neck - root)
        if curve is not None and len(curve) >= 2:
            p[2] = np.interp(p[1], curve[:, 0], curve[:, 1])
        targets[b] = p
    targets[spine[-1]] = neck
    neck_kids = [k for k in template.children.get(chest, []) if k not in (parents["lhumerus"], parents["rhumerus"])]
    if neck_kids:
        chain = [neck_kids[0]] + _longest_chain(template, neck_kids[0])
        if len(chain) >= 2:
            _split_chain(template, chain[:-1], neck, joints["head"], targets)
            targets[chain[-1]] = joints["crown"]
        else:
            targets[chain[0]] = joints["head"]
    return root, targets


def _bone_local_fit(skeleton, name, parent_rot, direction_world):
    """Channel angles (by rotation dof) that turn the bone's rest direction towards
    ``direction_world`` under ``parent_rot``, and the remaining local rotation."""
    bone = skeleton.bones[name]
    c = axis_matrix(skeleton, name)
    target_local = parent_rot.T @ direction_world
    rest = bone.direction / max(np.linalg.norm(bone.direction), 1e-12)
    rot_dofs = [d for d in bone.dofs if d in ROTATION_DOFS]
    order = "".join(d[1].upper() for d in rot_dofs)
    if not order:
        return np.zeros(0), np.eye(3)
    if len(order) == 3:
        m = c.T @ _swing(rest, target_local) @ c
        angles = matrix_to_euler(m, order)
        return angles, c @ euler_to_matrix(angles, order) @ c.T
    # Fewer DOFs: least squares on the reachable angles.

    def resid(a):
        return c @ euler_to_matrix(a, order) @ c.T @ rest - target_local

    # Several angle sets can reach the same direction (a 2-DOF bone flipped 180° about its
    # own axis); among the equally good ones take the smallest rotation from rest, so the
    # bind pose does not wring the skin.
    solutions = []
    for start in ([0.0] * len(order), [np.pi / 2] * len(order), [-np.pi / 2] * len(order)):
        sol = least_squares(resid, np.array(start), method="lm")
        angles = (sol.x + np.pi) % (2 * np.pi) - np.pi
        local = c @ euler_to_matrix(angles, order) @ c.T
        turn = float(np.arccos(np.clip((np.trace(local) - 1) / 2, -1.0, 1.0)))
        solutions.append((sol.cost, turn, angles, local))
    best_cost = min(s[0] for s in solutions)
    good = [s for s in solutions if s[0] <= best_cost + 1e-6]
    _, _, angles, local = min(good, key=lambda s: s[1])
    return angles, local


def _swing(a, b) -> np.ndarray:
    """Smallest rotation taking unit vector a onto unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    cosang = float(np.clip(a @ b, -1, 1))
    if s < 1e-12:
        if cosang > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        perp /= np.linalg.norm(perp)
        return 2 * np.outer(perp, perp) - np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = np.arctan2(s, cosang)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def _twist(axis, angle) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _limit_penalty(bone, angles):
    if not bone.limits:
        return 0.0
    rot = [i for i, d in enumerate(bone.dofs) if d in ROTATION_DOFS]
    pen = 0.0
    for a, i in zip(angles, rot):
        lo, hi = bone.limits[i]
        pen += max(0.0, lo - a) + max(0.0, a - hi)
    return pen


def fit_skeleton(template: Skeleton, joints: dict, spine_curve=None) -> FitResult:
    """Actor skeleton (template hierarchy, DOFs, axes, rest directions; fitted lengths) and
    the bind motion whose FK puts every bone end on its target."""
    root_pos, targets = skeleton_targets(template, joints, spine_curve)
    skel = copy.deepcopy(template)
    skel.source = None
    scale = skel.scale
    order = skel.topological_order()
    parents = skel.parents
    body_scale = float(
        np.linalg.norm(joints["crown"] - 0.5 * (joints["lankle"] + joints["rankle"]))
        / max(template_height(template), 1e-9)
    )
    world = {"root": np.eye(3)}
    ends = {"root": root_pos}
    channels = {}
    residuals = {}
    for name in order:
        bone = skel.bones[name]
        p = parents[name]
        start = ends[p]
        g_p = world[p]
        if name in targets:
            vec = targets[name] - start
            length = float(np.linalg.norm(vec))
        else:
            vec = g_p @ bone.direction
            length = bone.length * scale * body_scale
        if length < 1e-6:
            direction_world = g_p @ bone.direction
            length = 0.0
        else:
            direction_world = vec / np.linalg.norm(vec)
        rot_idx = [i for i, d in enumerate(bone.dofs) if d in ROTATION_DOFS]
        if len(rot_idx) == 3 and name in targets:
            local = _twisted_local(skel, name, g_p, direction_world, targets, ends, start)
        else:
            _, local = _bone_local_fit(skel, name, g_p, direction_world)
        c = axis_matrix(skel, name)
        if rot_idx:
            order_str = "".join(bone.dofs[i][1].upper() for i in rot_idx)
            angles = matrix_to_euler(c.T @ local @ c, order_str)
        else:
            angles = np.zeros(0)
        reached = g_p @ local @ bone.direction
        miss = float(np.degrees(angle_between(reached, direction_world)))
        if length > 0 and not rot_idx:
            # A bone without DOFs (CMU's hip bones) is a fixed offset: it takes the fitted
            # direction. Bones with DOFs keep the template's rest direction, so that the
            # pose-bone rotations of any take of the template mean the same on this actor;
            # where their DOFs cannot reach (a twist-only wrist) the end misses a little
            # and the children aim from where it landed.
            new_dir = (g_p @ local).T @ direction_world
            bone.direction = new_dir / np.linalg.norm(new_dir)
            reached = direction_world
        elif miss > 0.01 and length > 0:
            residuals[name] = {"deg": round(miss, 3), "mm": round(1000 * length * 2 * np.sin(np.radians(miss) / 2), 2)}
        bone.length = length / scale
        values = np.zeros(len(bone.dofs))
        values[rot_idx] = angles
        channels[name] = values[None, :]
        world[name] = g_p @ local
        ends[name] = start + reached * length
    root_values = np.zeros(len(skel.root.order))
    for i, d in enumerate(skel.root.order):
        if d in TRANSLATION_DOFS:
            root_values[i] = root_pos[TRANSLATION_DOFS.index(d)] / scale
    channels["root"] = root_values[None, :]
    skel.root.position = np.zeros(3)
    bind = Motion(np.array([1]), channels)
    return FitResult(skel, bind, targets, residuals)


def _twisted_local(skel, name, g_p, direction_world, targets, ends, start):
    """Local rotation of a 3-DOF bone: the swing onto its target plus the twist about it
    that lets its limited-DOF children (a hinge elbow or knee) reach theirs best."""
    bone = skel.bones[name]
    target_local = g_p.T @ direction_world
    swing = _swing(bone.direction, target_local)
    kids = [
        k
        for k in skel.children.get(name, [])
        if k in targets and len([d for d in skel.bones[k].dofs if d in ROTATION_DOFS]) < 3
    ]
    end = start + direction_world * np.linalg.norm(targets[name] - start)
    if not kids:
        return swing

    def residual(theta):
        local = _twist(target_local, theta) @ swing
        g = g_p @ local
        total = 0.0
        for k in kids:
            vec = targets[k] - end
            if np.linalg.norm(vec) < 1e-9:
                continue
            d = vec / np.linalg.norm(vec)
            angles, kl = _bone_local_fit(skel, k, g, d)
            reached = g @ kl @ skel.bones[k].direction
            total += float(angle_between(reached, d)) + 2.0 * _limit_penalty(skel.bones[k], angles)
        return total

    def cost(theta):
        # A twist away from the swing costs a little, so a near-straight knee does not
        # buy a tiny residual with a half-turn of the thigh (which would wring the skin).
        wrapped = (theta + np.pi) % (2 * np.pi) - np.pi
        return residual(theta) + TWIST_COST * abs(wrapped)

    grid = np.linspace(-np.pi, np.pi, 37)
    values = [cost(t) for t in grid]
    t0 = grid[int(np.argmin(values))]
    res = minimize_scalar(cost, bounds=(t0 - 0.2, t0 + 0.2), method="bounded", options={"xatol": 1e-4})
    theta = res.x if res.fun <= min(values) else t0
    # Within the basin the penalty chose, reach the child exactly if a little more twist can.
    exact = minimize_scalar(residual, bounds=(theta - 0.3, theta + 0.3), method="bounded", options={"xatol": 1e-6})
    if exact.fun < residual(theta):
        theta = exact.x
    if residual(0.0) <= residual(theta) + 1e-6:
        theta = 0.0  # no twist needed: keep the swing
    return _twist(target_local, theta) @ swing
