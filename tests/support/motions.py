"""Motions and skeletons that are not in assets/, and an independent FK to check against.

``reference_fk`` is written from the ASF/AMC description alone (its own parsing, scipy
rotations, one frame at a time), so agreement with ``pipeline.motion.kinematics`` is evidence,
not a tautology.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.motion import acclaim
from pipeline.motion.acclaim import ROTATION_DOFS, TRANSLATION_DOFS, Motion

ASSETS = Path(__file__).resolve().parents[2] / "assets"


def scrambled_skeleton_text(base_asf: Path, seed: int, radians: bool = False) -> str:
    """A CMU skeleton with random bone axes, axis orders and dof orders (and optionally
    angles in radians): the same names and hierarchy, different conventions."""
    rng = np.random.default_rng(seed)
    text = base_asf.read_text()
    orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
    k = 1.0 if not radians else math.pi / 180

    def axis(match):
        angles = rng.uniform(-90, 90, 3) * k
        return f"axis {angles[0]:.6f} {angles[1]:.6f} {angles[2]:.6f} {rng.choice(orders)}"

    text = re.sub(r"axis\s+\S+\s+\S+\s+\S+\s+XYZ", axis, text)

    def dof(match):
        dofs = match.group(1).split()
        rng.shuffle(dofs)
        return "dof " + " ".join(dofs)

    text = re.sub(r"dof ((?:r[xyz] ?)+)", dof, text)
    # Limits would no longer match the shuffled dofs one to one; drop them.
    text = re.sub(r"\n\s*limits[^\n]*(\n\s*\([^\n]*)*", "", text)
    text = text.replace("orientation 0 0 0", "orientation 10 -5 3" if not radians else "orientation 0.17 -0.09 0.05")
    text = text.replace("axis XYZ", "axis " + str(rng.choice(orders)), 1)
    order = ["TX", "TY", "TZ", "RX", "RY", "RZ"]
    rng.shuffle(order)
    text = text.replace("order TX TY TZ RX RY RZ", "order " + " ".join(order))
    if radians:
        text = text.replace("angle deg", "angle rad")
    return text


def random_motion_text(asf_text: str, n_frames: int, seed: int, radians: bool = False, first_frame: int = 1) -> str:
    """A smooth random take for a skeleton given as ASF text (any dof orders)."""
    rng = np.random.default_rng(seed)
    segments = _dof_lines(asf_text)
    t = np.linspace(0, 1, n_frames)[:, None]
    lines = ["#!OML:ASF generated", ":FULLY-SPECIFIED", ":RADIANS" if radians else ":DEGREES"]
    curves = {}
    for name, dofs in segments.items():
        freq = rng.uniform(0.5, 3, len(dofs))
        phase = rng.uniform(0, 2 * np.pi, len(dofs))
        amp = np.array([rng.uniform(5, 25) if d.startswith("t") else rng.uniform(10, 80) for d in dofs])
        values = amp * np.sin(2 * np.pi * freq * t + phase)
        for i, d in enumerate(dofs):
            if d.startswith("r") and radians:
                values[:, i] = np.radians(values[:, i])
        curves[name] = values
    for f in range(n_frames):
        lines.append(str(first_frame + f))
        for name, values in curves.items():
            lines.append(name + " " + " ".join(f"{v:.6f}" for v in values[f]))
    return "\n".join(lines) + "\n"


def _dof_lines(asf_text):
    segments = {}
    root_order = re.search(r"order ([A-Z ]+)\n", asf_text).group(1).split()
    segments["root"] = [d.lower() for d in root_order]
    for block in re.findall(r"begin(.*?)end", asf_text.split(":bonedata")[1].split(":hierarchy")[0], re.S):
        name = re.search(r"name (\S+)", block).group(1)
        dof = re.search(r"dof ([^\n]+)", block)
        if dof:
            segments[name] = dof.group(1).split()
    return segments


# ----------------------------------------------------------------------------- reference FK


def _parse_reference(asf_text):
    units = re.search(r"length ([\d.eE+-]+)", asf_text)
    length_unit = float(units.group(1)) if units else 1.0
    radians = "angle rad" in asf_text
    deg = 1.0 if radians else math.pi / 180
    root_order = [d.lower() for d in re.search(r"order ([A-Z ]+)\n", asf_text).group(1).split()]
    root_axis = re.search(r":root.*?axis (\w+)", asf_text, re.S).group(1)
    orient = [float(v) * deg for v in re.search(r"orientation ([^\n]+)", asf_text).group(1).split()]
    position = [float(v) for v in re.search(r"position ([^\n]+)", asf_text).group(1).split()]
    bones = {}
    body = asf_text.split(":bonedata")[1].split(":hierarchy")[0]
    for block in re.findall(r"begin(.*?)\n\s*end", body, re.S):
        name = re.search(r"name (\S+)", block).group(1)
        direction = np.array([float(v) for v in re.search(r"direction ([^\n]+)", block).group(1).split()])
        length = float(re.search(r"length ([^\n]+)", block).group(1).split()[0])
        axis = re.search(r"axis ([^\n]+)", block).group(1).split()
        dof = re.search(r"dof ([^\n]+)", block)
        bones[name] = dict(
            direction=direction / np.linalg.norm(direction),
            length=length,
            axis=[float(v) * deg for v in axis[:3]],
            axis_order=axis[3],
            dofs=dof.group(1).split() if dof else [],
        )
    hierarchy = {}
    for line in asf_text.split(":hierarchy")[1].splitlines():
        tokens = line.split()
        if tokens and tokens[0] not in ("begin", "end"):
            hierarchy[tokens[0]] = tokens[1:]
    return dict(
        scale=0.0254 / length_unit,
        root_order=root_order,
        root_axis=root_axis,
        orient=orient,
        position=position,
        bones=bones,
        hierarchy=hierarchy,
    )


def _euler(angles, order):
    # scipy's lower-case (extrinsic) 'xyz' applies X first, which is ASF's meaning.
    if not order:
        return np.eye(3)
    return Rotation.from_euler(order.lower(), angles).as_matrix()


def reference_fk(asf_text: str, amc_text: str) -> dict[str, np.ndarray]:
    """Bone end positions in metres, {bone: (frames, 3)}, plus 'root'."""
    s = _parse_reference(asf_text)
    radians_amc = ":RADIANS" in amc_text
    frames, current = [], None
    for line in amc_text.splitlines():
        line = line.split("#")[0].strip()
        if not line or line.startswith(":"):
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].isdigit():
            current = {}
            frames.append(current)
        else:
            current[tokens[0]] = [float(v) for v in tokens[1:]]
    out = {name: [] for name in ["root", *s["bones"]]}
    for frame in frames:
        root_vals = frame.get("root", [0.0] * len(s["root_order"]))
        pos = list(s["position"])
        rot_angles, rot_order = [], ""
        for d, v in zip(s["root_order"], root_vals):
            if d.startswith("t"):
                pos["xyz".index(d[1])] = v
            else:
                rot_angles.append(v if radians_amc else math.radians(v))
                rot_order += d[1]
        c = _euler(s["orient"], s["root_axis"])
        root_g = c @ _euler(rot_angles, rot_order) @ c.T
        root_pos = np.array(pos) * s["scale"]
        out["root"].append(root_pos)

        def visit(parent_name, parent_g, parent_end):
            for child in s["hierarchy"].get(parent_name, []):
                b = s["bones"][child]
                vals = frame.get(child, [0.0] * len(b["dofs"]))
                angles = [v if radians_amc else math.radians(v) for v in vals]
                order = "".join(d[1] for d in b["dofs"])
                c = _euler(b["axis"], b["axis_order"])
                g = parent_g @ c @ _euler(angles, order) @ c.T
                end = parent_end + g @ b["direction"] * b["length"] * s["scale"]
                out[child].append(end)
                visit(child, g, end)

        visit("root", root_g, root_pos)
    return {k: np.array(v) for k, v in out.items()}


SYNTHETIC_ASF = """\
# synthetic test skeleton
:version 1.10
:name synthetic
:units
  mass 1.0
  length {length_unit}
  angle rad
:root
  order RZ TX RX TY RY TZ
  axis ZXY
  position 1.5 30.0 -2.0
  orientation 0.3 -0.2 0.5
:bonedata
  begin
    id 1
    name spine
    direction 0.1 1.0 0.2
    length 12.0
    axis 0.4 0.1 -0.3 ZYX
    dof rz ry rx
    limits (-0.5 0.5)
           (-1.0 1.2)
           (-0.3 0.8)
  end
  begin
    id 2
    name neck
    direction 0 1 0
    length 4.0
    axis 0 0 0.2 YZX
    dof rz rx
  end
  begin
    id 3
    name nub
    direction 0 0 1
    length 0
    axis 0.2 0.0 0.0 XZY
    dof ry
  end
  begin
    id 4
    name arm
    direction -1 0.2 0.1
    length 10.0
    axis 0.7 -0.4 1.1 YXZ
    dof rx ry
    limits (-1.5 0.2)
           (-0.7 2.0)
  end
  begin
    id 5
    name forearm
    direction -1 0 0
    length 9.0
    axis 0 0 0 XYZ
    dof rz
    limits (0.0 2.5)
  end
  begin
    id 6
    name leg
    direction 0.2 -1 0.05
    length 15.0
    axis 0.0 0.3 0.0 ZXY
    dof ry rx rz
  end
  begin
    id 7
    name slider
    direction 0 -1 0
    length 6.0
    axis 0.3 0.2 0.1 XYZ
    dof tx rz ty ry
  end
  begin
    id 8
    name fixed
    direction 0 -1 1
    length 3.0
    axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root spine leg
    spine neck arm
    neck nub
    arm forearm
    leg slider
    slider fixed
  end
"""


def synthetic_skeleton(tmp_path, length_unit: float = 1.0):
    path = tmp_path / "synthetic.asf"
    path.write_text(SYNTHETIC_ASF.format(length_unit=length_unit))
    return acclaim.read_asf(path)


def random_motion(skeleton, n_frames: int, seed: int = 0, spread: float = math.pi) -> Motion:
    """Uniform random angles in ±spread, root and bone translations of a few units."""
    rng = np.random.default_rng(seed)
    channels = {}
    for seg, dofs in skeleton.channel_layout().items():
        values = np.zeros((n_frames, len(dofs)))
        for i, d in enumerate(dofs):
            if d in ROTATION_DOFS:
                values[:, i] = rng.uniform(-spread, spread, n_frames)
            elif d in TRANSLATION_DOFS:
                values[:, i] = rng.uniform(-5, 5, n_frames) + (20 if seg == "root" else 0)
        channels[seg] = values
    return Motion(np.arange(1, n_frames + 1), channels)
