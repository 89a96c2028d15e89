"""BVH export of Acclaim motions, and a BVH reader to check such files (and others).

Joints carry the ASF bone names; a joint's origin is its bone's start, so a joint's OFFSET
is its parent bone's rest vector, and a leaf bone's end becomes an End Site. Every ASF bone
rests with identity world rotation, so the BVH rest pose is the ASF rest pose and each
joint's BVH rotation is the bone's parent-relative rotation L = C·M·C⁻¹. Y stays up.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core import FileFormatError, atomic_write, euler_to_matrix, matrix_to_euler
from .acclaim import INCH, Motion, Skeleton
from .kinematics import local_rotations, root_translation

SCALES = ("metres", "inches", "asf")
# "Zrotation Yrotation Xrotation" composes as Rz·Ry·Rx, which is our Euler order "XYZ".
_CHANNELS_ROT = "Zrotation Yrotation Xrotation"


def unit_scale(skeleton: Skeleton, scale: str) -> float:
    if scale == "metres":
        return skeleton.scale
    if scale == "inches":
        return skeleton.scale / INCH
    if scale == "asf":
        return 1.0
    raise ValueError(f"unknown scale {scale!r}; choose one of {', '.join(SCALES)}")


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def format_bvh(skeleton: Skeleton, motion: Motion, fps: float = 120.0, scale: str = "metres") -> str:
    if fps <= 0:
        raise ValueError("fps must be positive")
    k = unit_scale(skeleton, scale)
    names, local = local_rotations(skeleton, motion)
    index = {name: j for j, name in enumerate(names)}
    children = skeleton.children

    def rest_vector(name):
        if name == "root":
            return np.zeros(3)
        bone = skeleton.bones[name]
        return bone.direction * bone.length * k

    lines = ["HIERARCHY"]
    joint_order: list[str] = []

    def write_joint(name, parent, depth):
        pad = "  " * depth
        keyword = "ROOT" if parent is None else "JOINT"
        lines.append(f"{pad}{keyword} {name}")
        lines.append(f"{pad}{{")
        offset = skeleton.root.position * k if parent is None else rest_vector(parent)
        if parent is None:
            offset = np.zeros(3)
        lines.append(f"{pad}  OFFSET " + " ".join(_fmt(v) for v in offset))
        if parent is None:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {_CHANNELS_ROT}")
        else:
            lines.append(f"{pad}  CHANNELS 3 {_CHANNELS_ROT}")
        joint_order.append(name)
        kids = children.get(name, [])
        for kid in kids:
            write_joint(kid, name, depth + 1)
        if not kids and name != "root":
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET " + " ".join(_fmt(v) for v in rest_vector(name)))
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    write_joint("root", None, 0)
    lines += ["MOTION", f"Frames: {motion.n_frames}", f"Frame Time: {1.0 / fps:.8f}"]

    columns = [root_translation(skeleton, motion) * k]
    for name in joint_order:
        angles = matrix_to_euler(local[:, index[name]], "XYZ")
        if motion.n_frames > 1:
            angles = np.unwrap(angles, axis=0)
        columns.append(np.degrees(angles[:, ::-1]))  # Z Y X to match the channel list
    table = np.concatenate(columns, axis=1)
    lines.extend(" ".join(_fmt(v) for v in row) for row in table)
    lines.append("")
    return "\n".join(lines)


def write_bvh(skeleton: Skeleton, motion: Motion, path, fps: float = 120.0, scale: str = "metres") -> None:
    text = format_bvh(skeleton, motion, fps=fps, scale=scale)
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)


@dataclass
class BvhFile:
    """A BVH file as read: its joints (root first, in file order) and the motion table.

    ``channels[j]`` lists joint j's channel names as the file gives them (``Xposition``,
    ``Zrotation``…); ``values`` holds one row per frame, the columns in joint then channel
    order. ``end_sites`` maps a joint to the offset of its End Site.
    """

    names: list[str]
    parents: list[int]  # -1 for the root
    offsets: np.ndarray  # (J, 3)
    channels: list[list[str]]
    end_sites: dict[str, np.ndarray]
    frame_time: float
    values: np.ndarray  # (F, total channels)

    @property
    def n_frames(self) -> int:
        return len(self.values)

    def _columns(self, j: int) -> int:
        return sum(len(c) for c in self.channels[:j])

    def local_rotations(self, name: str) -> np.ndarray:
        """(F, 3, 3) rotations of joint ``name`` relative to its parent: the rotation
        channels compose as the file lists them, R = R1·R2·R3 (BVH's convention)."""
        j = self.names.index(name)
        start = self._columns(j)
        axes, columns = [], []
        for k, channel in enumerate(self.channels[j]):
            if channel.endswith("rotation"):
                axes.append(channel[0].upper())
                columns.append(start + k)
        if not axes:
            return np.broadcast_to(np.eye(3), (self.n_frames, 3, 3)).copy()
        angles = np.radians(self.values[:, columns])
        return euler_to_matrix(angles[:, ::-1], "".join(reversed(axes)))

    def positions(self, name: str) -> np.ndarray:
        """(F, 3) position channels of joint ``name`` (zeros for those it lacks)."""
        j = self.names.index(name)
        start = self._columns(j)
        out = np.zeros((self.n_frames, 3))
        for k, channel in enumerate(self.channels[j]):
            if channel.endswith("position"):
                out[:, "XYZ".index(channel[0].upper())] = self.values[:, start + k]
        return out


_CHANNEL_NAMES = {f"{a}{kind}" for a in "XYZ" for kind in ("position", "rotation")}


def read_bvh(path) -> BvhFile:
    """Read a BVH file; a malformed one is a :class:`FileFormatError` naming the line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise FileFormatError(path, f"cannot be read ({exc.strerror})") from None
    tokens = [(tok, n) for n, line in enumerate(text.splitlines(), start=1) for tok in line.split()]
    pos = 0

    def take(what="more"):
        nonlocal pos
        if pos >= len(tokens):
            raise FileFormatError(path, f"ends early: expected {what}")
        pos += 1
        return tokens[pos - 1]

    def number(what):
        tok, line = take(what)
        try:
            return float(tok)
        except ValueError:
            raise FileFormatError(path, f"expected {what}, found {tok!r}", line) from None

    def expect(word):
        tok, line = take(word)
        if tok != word:
            raise FileFormatError(path, f"expected {word!r}, found {tok!r}", line)

    expect("HIERARCHY")
    names, parents, offsets, channels, end_sites, stack = [], [], [], [], {}, []
    while True:
        tok, line = take("a joint or MOTION")
        if tok in ("ROOT", "JOINT"):
            if (tok == "ROOT") != (not stack):
                raise FileFormatError(path, f"{tok} where {'JOINT' if stack else 'ROOT'} was expected", line)
            name = take("a joint name")[0]
            expect("{")
            expect("OFFSET")
            offset = [number("an offset") for _ in range(3)]
            expect("CHANNELS")
            count = int(number("a channel count"))
            listed = [take("a channel") for _ in range(count)]
            bad = [(c, n) for c, n in listed if c not in _CHANNEL_NAMES]
            if bad:
                raise FileFormatError(path, f"joint {name!r}: unknown channel {bad[0][0]!r}", bad[0][1])
            listed = [c for c, _ in listed]
            names.append(name)
            parents.append(stack[-1] if stack else -1)
            offsets.append(offset)
            channels.append(listed)
            stack.append(len(names) - 1)
        elif tok == "End":
            expect("Site")
            expect("{")
            expect("OFFSET")
            if not stack:
                raise FileFormatError(path, "End Site outside a joint", line)
            end_sites[names[stack[-1]]] = np.array([number("an offset") for _ in range(3)])
            expect("}")
        elif tok == "}":
            if not stack:
                raise FileFormatError(path, "unbalanced '}'", line)
            stack.pop()
        elif tok == "MOTION" and not stack and names:
            break
        else:
            raise FileFormatError(path, f"unexpected {tok!r} in the hierarchy", line)
    expect("Frames:")
    n_frames = int(number("the frame count"))
    expect("Frame")
    expect("Time:")
    frame_time = number("the frame time")
    width = sum(len(c) for c in channels)
    rest = tokens[pos:]
    if len(rest) != n_frames * width:
        raise FileFormatError(
            path, f"the motion holds {len(rest)} values, expected {n_frames} frames × {width} channels"
        )
    try:
        values = np.array([float(tok) for tok, _ in rest], dtype=float).reshape(n_frames, width)
    except ValueError:
        bad = next((tok, line) for tok, line in rest if not _is_number(tok))
        raise FileFormatError(path, f"expected a number, found {bad[0]!r}", bad[1]) from None
    return BvhFile(
        names, parents, np.array(offsets, dtype=float).reshape(-1, 3), channels, end_sites, frame_time, values
    )


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True
