"""The refinement's forward model: one pose of the actor's surface points, and their exact
derivatives with respect to the refined parameters, in one pass.

A rotation channel of joint b turns every bone at or below b about b's start s_b, about one
world axis ω. Linear blend skinning is linear in the bone transforms, so a skinned point
p = Σ_j w_j q_j (q_j: the point carried by bone j alone) moves by

    ∂p/∂θ = ω × (Σ_{j ≤ b} w_j q_j − (Σ_{j ≤ b} w_j) s_b)

and a root translation moves every point alike. For an Euler channel ω is the channel's
axis after the rotations applied after it; for a joint solved as a rotation vector z about
an anchor (M = M_anchor·exp(z)) it is the joint's frame times the right Jacobian of exp.
One forward-kinematics pass, one skinning pass and one product over the joints give every
derivative, where one-sided differences skin the pose once more per parameter.
"""

from __future__ import annotations

import numpy as np

from ..actor import sparse_influences
from ..core import ASF_TO_WORLD, PipelineError, euler_to_matrix
from ..motion import ROTATION_DOFS, TRANSLATION_DOFS, Motion, Skeleton, axis_matrix

_AXES = np.eye(3)


def _axis_rotation(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    j, k = (axis + 1) % 3, (axis + 2) % 3
    out = np.eye(3)
    out[j, j] = out[k, k] = c
    out[j, k], out[k, j] = -s, s
    return out


def _exp_and_right_jacobian(z) -> tuple[np.ndarray, np.ndarray]:
    """exp([z]×) and the right Jacobian J_r(z) of SO(3): exp([z + δ]×) ≈ exp([z]×)·exp([J_r δ]×)."""
    theta = float(np.linalg.norm(z))
    k = np.array([[0.0, -z[2], z[1]], [z[2], 0.0, -z[0]], [-z[1], z[0], 0.0]])
    if theta < 1e-8:
        return np.eye(3) + k, np.eye(3) - 0.5 * k
    a, b = np.sin(theta) / theta, (1.0 - np.cos(theta)) / theta**2
    c = (theta - np.sin(theta)) / theta**3
    k2 = k @ k
    return np.eye(3) + a * k + b * k2, np.eye(3) - b * k + c * k2


class PosedSkin:
    """Surface points (P, 3, world) of one pose and their derivatives (3, P, n) with respect
    to the refiner's parameters.

    ``layout``: the refiner's parameters, (segment, channel index, "r"/"t", bounds);
    ``balls``: (layout columns, Euler order) of joints solved as rotation vectors. Channels
    the refiner holds come with the motion given to :meth:`frame`. The skin's bones must be
    the skeleton's segments (root first, in topological order).
    """

    def __init__(self, skeleton: Skeleton, skin, layout, balls):
        names = ["root", *skeleton.topological_order()]
        if list(skin.bone_names) != names:
            raise PipelineError("the actor's skin bones are not its skeleton's segments in order")
        for name in names[1:]:
            if any(d in TRANSLATION_DOFS for d in skeleton.bones[name].dofs):
                raise PipelineError(f"bone {name} has translation channels, which the analytic model lacks")
        index = {n: j for j, n in enumerate(names)}
        self.skeleton, self.names = skeleton, names
        self.parents = [-1] + [index[skeleton.parents[n]] for n in names[1:]]
        self.scale = skeleton.scale
        self.axes = [axis_matrix(skeleton, n) for n in names]
        self.dofs = [list(skeleton.dofs(n)) for n in names]
        self.rot = [[i for i, d in enumerate(dofs) if d in ROTATION_DOFS] for dofs in self.dofs]
        self.orders = [[ROTATION_DOFS.index(dofs[i]) for i in rot] for dofs, rot in zip(self.dofs, self.rot)]
        self.bones = [None] + [skeleton.bones[n] for n in names[1:]]
        self.layout = list(layout)
        ball_joint = {}
        for cols, _ in balls:
            ball_joint[index[layout[cols[0]][0]]] = np.asarray(cols)
        self.balls = ball_joint
        self.solved = sorted({index[s] for s, _, kind, _ in layout if kind == "r"} | set(ball_joint))
        # per parameter: (joint, kind, position in the joint's Euler sequence / rotation-vector
        # component / translation axis)
        self.params = []
        for k, (seg, i, kind, _) in enumerate(layout):
            j = index[seg]
            if kind == "t":
                self.params.append((j, "t", TRANSLATION_DOFS.index(self.dofs[j][i])))
            elif j in ball_joint:
                self.params.append((j, "b", int(np.nonzero(ball_joint[j] == k)[0][0])))
            else:
                self.params.append((j, "r", self.rot[j].index(i)))
        idx, w = sparse_influences(skin.weights)
        self.vertices = np.asarray(skin.rest_vertices, dtype=float)
        self.influence, self.weight = idx, w
        self.rest_rotations = np.asarray(skin.rest_rotations, dtype=float)
        self.rest_origins = np.asarray(skin.rest_origins, dtype=float)
        below = np.zeros((len(names), len(names)), dtype=bool)  # below[b, j]: j is b or under it
        for j in range(len(names)):
            b = j
            while b >= 0:
                below[b, j] = True
                b = self.parents[b]
        self.rot_joints = sorted({j for j, kind, _ in self.params if kind != "t"})
        rows = {j: r for r, j in enumerate(self.rot_joints)}
        self.rot_row = [rows.get(j, -1) for j, _, _ in self.params]
        below_weight = below[self.rot_joints][:, idx] * w[None]  # (B, V, k)
        self.below_weight_v = np.ascontiguousarray(below_weight.transpose(1, 0, 2))  # (V, B, k)
        self.below_sum_v = self.below_weight_v.sum(axis=2)  # (V, B)
        self.rot_row = np.array(self.rot_row)
        # a root translation moves every point alike (the weights of a point sum to one)
        self.translation_cols = np.array([k for k, (_, kind, _) in enumerate(self.params) if kind == "t"], dtype=int)
        # per joint turned: its parameters' rows among the rotations, and their columns in a
        # (V, 3n) view of the derivatives
        rot_index = np.cumsum([kind != "t" for _, kind, _ in self.params]) - 1
        self.joint_params = []
        for r in range(len(self.rot_joints)):
            ks = [k for k in range(len(self.params)) if self.params[k][1] != "t" and self.rot_row[k] == r]
            self.joint_params.append((rot_index[ks], np.concatenate([np.arange(3 * k, 3 * k + 3) for k in ks])))
        self.rotating = np.array([kind != "t" for _, kind, _ in self.params], dtype=bool)
        self.translation_motion = np.array(
            [self.scale * ASF_TO_WORLD @ _AXES[pos] for _, kind, pos in self.params if kind == "t"]
        ).reshape(-1, 3)

    def frame(self, motion: Motion, x0) -> _Frame:
        """The evaluator of one start: ``motion`` (one frame, with ``x0`` and the held
        channels set) gives every channel the parameters leave alone."""
        return _Frame(self, motion, np.asarray(x0, dtype=float))


class _Frame:
    def __init__(self, model: PosedSkin, motion: Motion, x0):
        self.model = model
        self.values = []
        for name, dofs in zip(model.names, model.dofs):
            v = motion.channels.get(name)
            self.values.append(np.zeros(len(dofs)) if v is None else np.asarray(v[0], dtype=float).copy())
        self.local = []  # C·M·Cᵀ of the joints the parameters leave alone
        self.bone = [np.zeros(3)]  # each bone's vector in its own frame, metres
        for j in range(len(model.names)):
            m = np.eye(3)
            if model.rot[j] and j not in model.solved:
                order = "".join("XYZ"[a] for a in model.orders[j])
                m = euler_to_matrix(self.values[j][model.rot[j]], order)
            self.local.append(model.axes[j] @ m @ model.axes[j].T)
            if j:
                bone = model.bones[j]
                length = bone.length + (self.values[j][bone.dofs.index("l")] if "l" in bone.dofs else 0.0)
                self.bone.append(np.asarray(bone.direction, dtype=float) * length * model.scale)
        self.anchor = {
            j: euler_to_matrix(x0[cols], "".join("XYZ"[a] for a in model.orders[j])) for j, cols in model.balls.items()
        }

    def points(self, z, offset, derivatives: bool = True):
        """World points (P, 3) of parameters ``z`` (ball joints as rotation vectors about the
        start's rotation) and, if asked, their derivatives, one (P, n) array per world axis:
        (3, P, n)."""
        points, state = self._pose(z, offset)
        return (points, self._derivatives(*state)) if derivatives else points

    def points_deferred(self, z, offset):
        """The points of :meth:`points` and a function giving their derivatives when called:
        a solver needs the derivatives only at the steps it accepts."""
        points, state = self._pose(z, offset)
        return points, lambda: self._derivatives(*state)

    def _pose(self, z, offset):
        m = self.model
        z = np.asarray(z, dtype=float)
        values = [v.copy() for v in self.values]
        for k, (j, kind, pos) in enumerate(m.params):
            if kind != "b":
                values[j][m.layout[k][1]] = z[k]
        count = len(m.names)
        local = list(self.local)
        after = {}  # joint → per Euler position, the product of the rotations applied after it
        ball_axes = {}
        for j in m.solved:
            if j in m.balls:
                turn, jr = _exp_and_right_jacobian(z[m.balls[j]])
                channel = self.anchor[j] @ turn
                ball_axes[j] = channel @ jr
            else:
                rs = [_axis_rotation(a, values[j][i]) for a, i in zip(m.orders[j], m.rot[j])]
                channel, products = np.eye(3), [None] * len(rs)
                for p in range(len(rs) - 1, -1, -1):
                    products[p] = channel
                    channel = channel @ rs[p]
                after[j] = products
            local[j] = m.axes[j] @ channel @ m.axes[j].T
        g = np.empty((count, 3, 3))
        starts = np.empty((count, 3))
        ends = np.empty((count, 3))
        root = np.asarray(m.skeleton.root.position, dtype=float).copy()
        for i, d in enumerate(m.dofs[0]):
            if d in TRANSLATION_DOFS:
                root[TRANSLATION_DOFS.index(d)] = values[0][i]
        starts[0] = ends[0] = root * m.scale
        g[0] = local[0]
        for j in range(1, count):
            p = m.parents[j]
            g[j] = g[p] @ local[j]
            starts[j] = ends[p]
            ends[j] = ends[p] + g[j] @ self.bone[j]
        linear = g @ np.swapaxes(m.rest_rotations, 1, 2)
        shift = starts - np.einsum("jab,jb->ja", linear, m.rest_origins)
        lin = linear[m.influence]  # (V, k, 3, 3)
        v = m.vertices[:, None, :]
        q = lin[..., 0] * v[..., 0:1] + lin[..., 1] * v[..., 1:2] + lin[..., 2] * v[..., 2:3] + shift[m.influence]
        offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
        points = np.einsum("vk,vka->va", m.weight, q) @ ASF_TO_WORLD.T + offset
        return points, (g, starts, q, after, ball_axes)

    def _derivatives(self, g, starts, q, after, ball_axes):
        m = self.model
        carried = np.matmul(m.below_weight_v, q)  # (V, B, 3): Σ over the influences below each joint
        n, nv, rot = len(m.params), len(m.vertices), m.rotating
        frames = np.empty((len(m.rot_joints), 3, 3))
        for r, j in enumerate(m.rot_joints):
            p = m.parents[j]
            frames[r] = m.axes[j] if p < 0 else g[p] @ m.axes[j]
        local_axis = np.empty((n, 3))
        for k, (j, kind, pos) in enumerate(m.params):
            if kind == "b":
                local_axis[k] = ball_axes[j][:, pos]
            elif kind == "r":
                local_axis[k] = after[j][pos][:, m.orders[j][pos]]
        rows = m.rot_row[rot]
        w = np.einsum("kab,kb->ka", frames[rows], local_axis[rot])  # each rotation's world axis ω
        skew = np.zeros((len(w), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
        maps = np.swapaxes(ASF_TO_WORLD @ skew, 1, 2)  # a carried point (row) → its motion, world axes
        # the points turn about the joint's start: a parameter of joint b moves a point by its
        # map of (the point carried by the joints at or below b) less (their weight times b's
        # start); one product per joint for all of its parameters
        d = np.empty((nv, n, 3))
        pivots = starts[m.rot_joints]
        for r, (params, cols) in enumerate(m.joint_params):
            block = maps[params].transpose(1, 0, 2).reshape(3, -1)  # (3, 3·parameters of the joint)
            d.reshape(nv, -1)[:, cols] = carried[:, r] @ block - m.below_sum_v[:, r, None] * (pivots[r] @ block)
        d[:, m.translation_cols] = m.translation_motion
        return np.ascontiguousarray(d.transpose(2, 0, 1))
