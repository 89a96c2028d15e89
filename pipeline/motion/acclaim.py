"""Acclaim ASF (skeleton) and AMC (motion) files: reading, writing, retargeting.

Internally angles are radians and lengths stay in ASF length units; ``Skeleton.scale``
converts ASF lengths to metres (metres = value × 0.0254 / ``:units length``).

Channel conventions (the CMU viewer's): a bone's ``dof`` line lists its channels in the
order they are applied; rotation channels compose in that order, so ``dof rx ry rz`` is
M = Rz·Ry·Rx. Translation channels (tx ty tz) on a bone move its start along the bone's
local axes and ``l`` lengthens it; both are rare but kept exactly.

An AMC frame may omit a bone: it then keeps the previous frame's values (zero at the
first frame), which is how partially specified files are meant to be read.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import FileFormatError, write_text_atomic

INCH = 0.0254
ROTATION_DOFS = ("rx", "ry", "rz")
TRANSLATION_DOFS = ("tx", "ty", "tz")
VALID_DOFS = ROTATION_DOFS + TRANSLATION_DOFS + ("l",)
_ORDER_RE = re.compile(r"^[XYZ]{1,3}$")


@dataclass
class Bone:
    name: str
    direction: np.ndarray  # unit vector in ASF space, the bone's rest direction
    length: float  # ASF length units
    axis: np.ndarray  # radians
    axis_order: str = "XYZ"
    dofs: list[str] = field(default_factory=list)
    limits: list[tuple[float, float]] = field(default_factory=list)  # radians / ASF units
    id: int | None = None
    extra: dict[str, str] = field(default_factory=dict)  # bodymass, cofmass, …: kept verbatim

    @property
    def rotation_order(self) -> str:
        return "".join(d[1].upper() for d in self.dofs if d in ROTATION_DOFS)


@dataclass
class Root:
    order: list[str] = field(default_factory=lambda: ["tx", "ty", "tz", "rx", "ry", "rz"])
    axis_order: str = "XYZ"
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.zeros(3))  # radians

    @property
    def dofs(self) -> list[str]:
        return self.order

    @property
    def rotation_order(self) -> str:
        return "".join(d[1].upper() for d in self.order if d in ROTATION_DOFS)


@dataclass
class Skeleton:
    bones: dict[str, Bone]
    children: dict[str, list[str]]  # parent name ("root" included) → child names
    root: Root = field(default_factory=Root)
    name: str = "skeleton"
    version: str = "1.10"
    mass: float = 1.0
    length_unit: float = 1.0  # the ``:units length`` value
    angle_unit: str = "deg"
    documentation: str = ""
    source: str | None = None

    @property
    def scale(self) -> float:
        """ASF length units → metres."""
        return INCH / self.length_unit

    @property
    def parents(self) -> dict[str, str]:
        return {child: parent for parent, kids in self.children.items() for child in kids}

    def topological_order(self) -> list[str]:
        """Bone names, every parent before its children, siblings in hierarchy order."""
        order, stack = [], list(reversed(self.children.get("root", [])))
        while stack:
            name = stack.pop()
            order.append(name)
            stack.extend(reversed(self.children.get(name, [])))
        return order

    def dofs(self, name: str):
        """The channel names of segment ``name`` in AMC order ("root" included)."""
        return self.root.order if name == "root" else self.bones[name].dofs

    def channel_layout(self) -> dict[str, list[str]]:
        """Channel names of every segment that an AMC frame may carry, root first."""
        return {name: list(self.dofs(name)) for name in ("root", *self.bones)}


@dataclass
class Motion:
    """AMC frames: per segment, an array (frames × channels) in the skeleton's dof order.

    Rotation channels are radians; translation and length channels are ASF length units.
    """

    frame_ids: np.ndarray
    channels: dict[str, np.ndarray]
    source: str | None = None

    @property
    def n_frames(self) -> int:
        return int(len(self.frame_ids))

    def select(self, index) -> Motion:
        index = np.asarray(index)
        return Motion(self.frame_ids[index].copy(), {k: v[index].copy() for k, v in self.channels.items()}, self.source)


# --------------------------------------------------------------------------- tokenising


def _read_lines(path) -> list[tuple[int, str]]:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except IsADirectoryError:
        raise FileFormatError(path, "is a directory, expected a file") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    if "\x00" in text:
        raise FileFormatError(path, "binary data (NUL byte); not a text Acclaim file")
    lines = []
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append((number, line))
    return lines


def _float(path, number, token, what, allow_inf=False):
    try:
        value = float(token)
    except ValueError:
        raise FileFormatError(path, f"{what}: {token!r} is not a number", number) from None
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise FileFormatError(path, f"{what}: {token!r} is not a finite number", number)
    return value


def _floats(path, number, tokens, count, what):
    if len(tokens) != count:
        raise FileFormatError(path, f"{what}: expected {count} numbers, found {len(tokens)}", number)
    return np.array([_float(path, number, t, what) for t in tokens])


def _order(path, number, token, what):
    token = token.upper()
    if not _ORDER_RE.match(token) or len(set(token)) != len(token):
        raise FileFormatError(path, f"{what}: {token!r} is not an axis order like XYZ", number)
    return token


# --------------------------------------------------------------------------- ASF


def read_asf(path) -> Skeleton:
    """Parse an ASF file; every problem is a :class:`FileFormatError` with its line."""
    path = Path(path)
    lines = _read_lines(path)
    sections: dict[str, list[tuple[int, str]]] = {}
    section_line: dict[str, int] = {}
    current = None
    for number, line in lines:
        if line.startswith(":"):
            keyword, _, rest = line[1:].partition(" ")
            current = keyword.strip().lower()
            if current in sections and current in ("root", "bonedata", "hierarchy", "units"):
                raise FileFormatError(path, f"section :{current} appears twice", number)
            sections.setdefault(current, [])
            section_line[current] = number
            if rest.strip():
                sections[current].append((number, rest.strip()))
            continue
        if current is None:
            raise FileFormatError(path, f"text before the first section: {line!r}", number)
        sections[current].append((number, line))

    for required in ("root", "bonedata", "hierarchy"):
        if required not in sections:
            raise FileFormatError(path, f"missing section :{required}")

    skeleton = Skeleton(bones={}, children={}, source=str(path))
    if "version" in sections and sections["version"]:
        skeleton.version = sections["version"][0][1]
    if "name" in sections and sections["name"]:
        skeleton.name = sections["name"][0][1]
    if "documentation" in sections:
        skeleton.documentation = "\n".join(text for _, text in sections["documentation"])

    deg = True
    for number, line in sections.get("units", []):
        key, *values = line.split()
        key = key.lower()
        if not values:
            raise FileFormatError(path, f":units {key} has no value", number)
        if key == "length":
            skeleton.length_unit = _float(path, number, values[0], ":units length")
            if skeleton.length_unit <= 0:
                raise FileFormatError(path, ":units length must be positive", number)
        elif key == "mass":
            skeleton.mass = _float(path, number, values[0], ":units mass")
        elif key == "angle":
            unit = values[0].lower()
            if unit not in ("deg", "rad"):
                raise FileFormatError(path, f":units angle {values[0]!r} is neither deg nor rad", number)
            skeleton.angle_unit = unit
            deg = unit == "deg"
    to_rad = math.pi / 180.0 if deg else 1.0

    skeleton.root = _parse_root(path, sections["root"], to_rad)
    skeleton.bones = _parse_bonedata(path, sections["bonedata"], to_rad)
    skeleton.children = _parse_hierarchy(path, sections["hierarchy"], skeleton.bones, section_line["hierarchy"])
    return skeleton


def _parse_root(path, lines, to_rad) -> Root:
    root = Root()
    for number, line in lines:
        key, *values = line.split()
        key = key.lower()
        if key == "order":
            dofs = [v.lower() for v in values]
            bad = [d for d in dofs if d not in ROTATION_DOFS + TRANSLATION_DOFS]
            if bad:
                raise FileFormatError(path, f":root order: unknown channel {bad[0]!r}", number)
            if len(set(dofs)) != len(dofs):
                raise FileFormatError(path, ":root order: a channel is listed twice", number)
            root.order = dofs
        elif key == "axis":
            if len(values) != 1:
                raise FileFormatError(path, ":root axis: expected one order like XYZ", number)
            root.axis_order = _order(path, number, values[0], ":root axis")
        elif key == "position":
            root.position = _floats(path, number, values, 3, ":root position")
        elif key == "orientation":
            root.orientation = _floats(path, number, values, 3, ":root orientation") * to_rad
        else:
            raise FileFormatError(path, f":root: unknown keyword {key!r}", number)
    if len(root.axis_order) != 3:
        raise FileFormatError(path, ":root axis must name three axes")
    return root


def _parse_bonedata(path, lines, to_rad) -> dict[str, Bone]:
    bones: dict[str, Bone] = {}
    block: dict | None = None
    pending_limits = 0
    for number, line in lines:
        tokens = line.split()
        key = tokens[0].lower()
        if key == "begin":
            if block is not None:
                raise FileFormatError(path, "'begin' inside a bone block (missing 'end')", number)
            block = {"line": number, "limits": [], "extra": {}}
            continue
        if block is None:
            raise FileFormatError(path, f"{tokens[0]!r} outside a begin/end bone block", number)
        if key == "end":
            bone = _finish_bone(path, block, pending_limits)
            if bone.name in bones:
                raise FileFormatError(path, f"duplicate bone {bone.name!r}", block["line"])
            if bone.name == "root":
                raise FileFormatError(path, "a bone may not be called 'root'", block["line"])
            bones[bone.name] = bone
            block, pending_limits = None, 0
            continue
        if pending_limits and line.startswith("("):
            block["limits"].append(_limit(path, number, line, block, to_rad))
            pending_limits -= 1
            continue
        if pending_limits:
            raise FileFormatError(
                path, f"bone {block.get('name', '?')!r}: expected {pending_limits} more limit(s)", number
            )
        if key == "id":
            if len(tokens) != 2 or not tokens[1].lstrip("-").isdigit():
                raise FileFormatError(path, "id: expected one whole number", number)
            block["id"] = int(tokens[1])
        elif key == "name":
            if len(tokens) != 2:
                raise FileFormatError(path, "name: expected one bone name", number)
            block["name"] = tokens[1]
        elif key == "direction":
            direction = _floats(path, number, tokens[1:], 3, "direction")
            norm = float(np.linalg.norm(direction))
            if norm < 1e-12:
                raise FileFormatError(path, "direction: the zero vector has no direction", number)
            block["direction"] = direction / norm
            block["direction_line"] = number
        elif key == "length":
            block["length"] = _float(path, number, tokens[1] if len(tokens) > 1 else "", "length")
            if block["length"] < 0:
                raise FileFormatError(path, "length must not be negative", number)
        elif key == "axis":
            if len(tokens) != 5:
                raise FileFormatError(path, "axis: expected three angles and an order like XYZ", number)
            block["axis"] = _floats(path, number, tokens[1:4], 3, "axis") * to_rad
            block["axis_order"] = _order(path, number, tokens[4], "axis")
            if len(block["axis_order"]) != 3:
                raise FileFormatError(path, "axis: order must name three axes", number)
        elif key == "dof":
            dofs = [t.lower() for t in tokens[1:]]
            bad = [d for d in dofs if d not in VALID_DOFS]
            if bad:
                raise FileFormatError(path, f"dof: unknown channel {bad[0]!r}", number)
            if len(set(dofs)) != len(dofs):
                raise FileFormatError(path, "dof: a channel is listed twice", number)
            block["dofs"] = dofs
        elif key == "limits":
            block["dof_line"] = number
            pending_limits = len(block.get("dofs", []))
            rest = line[len(tokens[0]) :].strip()
            if not pending_limits:
                raise FileFormatError(path, "limits given for a bone without dof", number)
            if rest:
                block["limits"].append(_limit(path, number, rest, block, to_rad))
                pending_limits -= 1
        else:
            block["extra"][key] = " ".join(tokens[1:])
    if block is not None:
        raise FileFormatError(path, "bone block not closed with 'end'", block["line"])
    return bones


def _limit(path, number, text, block, to_rad):
    inner = text.strip()
    if not (inner.startswith("(") and inner.endswith(")")):
        raise FileFormatError(path, f"limits: {text!r} is not '(min max)'", number)
    values = inner[1:-1].replace(",", " ").split()
    if len(values) != 2:
        raise FileFormatError(path, f"limits: {text!r} is not '(min max)'", number)
    lo, hi = (_float(path, number, v, "limits", allow_inf=True) for v in values)
    dofs = block.get("dofs", [])
    if len(block["limits"]) >= len(dofs):
        raise FileFormatError(path, f"limits: more limits than the {len(dofs)} dof of the bone", number)
    dof = dofs[len(block["limits"])]
    if dof in ROTATION_DOFS:
        lo, hi = lo * to_rad, hi * to_rad
    if lo > hi:
        raise FileFormatError(path, f"limits: minimum {lo} is above maximum {hi}", number)
    return (lo, hi)


def _finish_bone(path, block, pending_limits) -> Bone:
    line = block["line"]
    if pending_limits:
        raise FileFormatError(path, f"bone {block.get('name', '?')!r}: {pending_limits} limit(s) missing", line)
    for key in ("name", "direction", "length"):
        if key not in block:
            raise FileFormatError(path, f"bone block without {key!r}", line)
    dofs = block.get("dofs", [])
    limits = block["limits"]
    if limits and len(limits) != len(dofs):
        raise FileFormatError(path, f"bone {block['name']!r}: {len(limits)} limits for {len(dofs)} dof", line)
    return Bone(
        name=block["name"],
        direction=block["direction"],
        length=block["length"],
        axis=block.get("axis", np.zeros(3)),
        axis_order=block.get("axis_order", "XYZ"),
        dofs=dofs,
        limits=limits,
        id=block.get("id"),
        extra=block["extra"],
    )


def _parse_hierarchy(path, lines, bones, section_number) -> dict[str, list[str]]:
    children: dict[str, list[str]] = {}
    parent_of: dict[str, str] = {}
    inside = False
    for number, line in lines:
        tokens = line.split()
        if tokens[0].lower() == "begin":
            inside = True
            continue
        if tokens[0].lower() == "end":
            inside = False
            continue
        if not inside:
            raise FileFormatError(path, ":hierarchy entries must be between begin and end", number)
        parent, kids = tokens[0], tokens[1:]
        for name in [parent, *kids]:
            if name != "root" and name not in bones:
                raise FileFormatError(path, f":hierarchy: unknown bone {name!r}", number)
        for kid in kids:
            if kid == "root":
                raise FileFormatError(path, ":hierarchy: 'root' cannot be a child", number)
            if kid in parent_of:
                raise FileFormatError(
                    path, f":hierarchy: bone {kid!r} has two parents ({parent_of[kid]!r} and {parent!r})", number
                )
            parent_of[kid] = parent
        children.setdefault(parent, []).extend(kids)
    # Every bone must hang off the root; a cycle is a set of bones that never reaches it.
    for name in bones:
        seen = [name]
        node = name
        while node != "root":
            if node not in parent_of:
                raise FileFormatError(path, f":hierarchy: bone {node!r} is not connected to the root", section_number)
            node = parent_of[node]
            if node in seen:
                cycle = " → ".join(seen[seen.index(node) :] + [node])
                raise FileFormatError(path, f":hierarchy: cycle {cycle}", section_number)
            seen.append(node)
    return children


def _fmt(value: float) -> str:
    if value == 0:
        return "0"
    return f"{value:.10g}"


def format_asf(skeleton: Skeleton) -> str:
    deg = skeleton.angle_unit == "deg"
    from_rad = 180.0 / math.pi if deg else 1.0
    out = [
        f":version {skeleton.version}",
        f":name {skeleton.name}",
        ":units",
        f"  mass {_fmt(skeleton.mass)}",
        f"  length {_fmt(skeleton.length_unit)}",
        f"  angle {skeleton.angle_unit}",
    ]
    if skeleton.documentation:
        out.append(":documentation")
        out.extend(f"  {line}" for line in skeleton.documentation.splitlines())
    root = skeleton.root
    out += [
        ":root",
        "  order " + " ".join(d.upper() for d in root.order),
        f"  axis {root.axis_order}",
        "  position " + " ".join(_fmt(v) for v in root.position),
        "  orientation " + " ".join(_fmt(v * from_rad) for v in root.orientation),
        ":bonedata",
    ]
    for n, bone in enumerate(skeleton.bones.values(), start=1):
        out.append("  begin")
        out.append(f"    id {bone.id if bone.id is not None else n}")
        out.append(f"    name {bone.name}")
        out.append("    direction " + " ".join(_fmt(v) for v in bone.direction))
        out.append(f"    length {_fmt(bone.length)}")
        out.append("    axis " + " ".join(_fmt(v * from_rad) for v in bone.axis) + f" {bone.axis_order}")
        for key, value in bone.extra.items():
            out.append(f"    {key} {value}")
        if bone.dofs:
            out.append("    dof " + " ".join(bone.dofs))
            if bone.limits:
                for i, ((lo, hi), dof) in enumerate(zip(bone.limits, bone.dofs)):
                    k = from_rad if dof in ROTATION_DOFS else 1.0
                    prefix = "    limits " if i == 0 else "           "
                    out.append(f"{prefix}({_fmt(lo * k)} {_fmt(hi * k)})")
        out.append("  end")
    out += [":hierarchy", "  begin"]
    for parent, kids in skeleton.children.items():
        if kids:
            out.append(f"    {parent} " + " ".join(kids))
    out += ["  end", ""]
    return "\n".join(out)


def write_asf(skeleton: Skeleton, path) -> None:
    write_text_atomic(path, format_asf(skeleton))


# --------------------------------------------------------------------------- AMC


def read_amc(path, skeleton: Skeleton) -> Motion:
    """Parse an AMC file against ``skeleton``; errors name the line and the bone."""
    path = Path(path)
    layout = skeleton.channel_layout()
    rotation_mask = {seg: np.array([d in ROTATION_DOFS for d in dofs], dtype=bool) for seg, dofs in layout.items()}
    degrees = True
    frames: list[int] = []
    rows: dict[str, list] = {seg: [] for seg in layout}
    current: dict[str, np.ndarray] = {seg: np.zeros(len(d)) for seg, d in layout.items()}
    seen_in_frame: set[str] = set()
    started = False
    lines = _read_lines(path)
    for number, line in lines:
        if line.startswith(":"):
            keyword = line[1:].split()[0].upper() if line[1:].split() else ""
            if keyword == "DEGREES":
                degrees = True
            elif keyword == "RADIANS":
                degrees = False
            elif keyword in ("FULLY-SPECIFIED", "FULLY_SPECIFIED"):
                pass
            else:
                raise FileFormatError(path, f"unknown keyword {line!r}", number)
            if started:
                raise FileFormatError(path, f"{line!r} after the first frame", number)
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].lstrip("-").isdigit():
            if started:
                for seg in layout:
                    rows[seg].append(current[seg].copy())
            frame = int(tokens[0])
            if frames and frame <= frames[-1]:
                raise FileFormatError(
                    path, f"frame {frame} follows frame {frames[-1]}; frame numbers must increase", number
                )
            frames.append(frame)
            started = True
            seen_in_frame = set()
            continue
        name, values = tokens[0], tokens[1:]
        if not started:
            raise FileFormatError(path, f"bone {name!r} before the first frame number", number)
        if name not in layout:
            raise FileFormatError(
                path, f"unknown bone {name!r} (not in {Path(skeleton.source or 'the skeleton').name})", number
            )
        if name in seen_in_frame:
            raise FileFormatError(path, f"bone {name!r} twice in frame {frames[-1]}", number)
        seen_in_frame.add(name)
        expected = len(layout[name])
        if len(values) != expected:
            dofs = " ".join(layout[name]) or "no dof"
            raise FileFormatError(
                path, f"bone {name!r} has {len(values)} values, its dof ({dofs}) needs {expected}", number
            )
        parsed = np.array([_float(path, number, v, f"bone {name!r}") for v in values])
        if degrees:
            parsed[rotation_mask[name]] *= math.pi / 180.0
        current[name] = parsed
    if not started:
        raise FileFormatError(path, "no frames")
    for seg in layout:
        rows[seg].append(current[seg].copy())
    channels = {seg: np.array(rows[seg], dtype=float).reshape(len(frames), len(layout[seg])) for seg in layout}
    return Motion(np.array(frames, dtype=int), channels, str(path))


def format_amc(motion: Motion, skeleton: Skeleton, degrees: bool = True) -> str:
    layout = skeleton.channel_layout()
    out = [
        f"#!OML:ASF {Path(skeleton.source).name if skeleton.source else skeleton.name}",
        ":FULLY-SPECIFIED",
        ":DEGREES" if degrees else ":RADIANS",
    ]
    segments = [seg for seg in layout if layout[seg]]
    converted = {}
    for seg in segments:
        values = np.asarray(motion.channels.get(seg, np.zeros((motion.n_frames, len(layout[seg])))), float)
        if values.shape != (motion.n_frames, len(layout[seg])):
            raise ValueError(f"motion channels for {seg!r} have shape {values.shape}")
        if degrees:
            values = values.copy()
            mask = np.array([d in ROTATION_DOFS for d in layout[seg]])
            values[:, mask] *= 180.0 / math.pi
        converted[seg] = values
    for f, frame in enumerate(motion.frame_ids):
        out.append(str(int(frame)))
        for seg in segments:
            out.append(seg + " " + " ".join(_fmt(v) for v in converted[seg][f]))
    out.append("")
    return "\n".join(out)


def write_amc(motion: Motion, skeleton: Skeleton, path, degrees: bool = True) -> None:
    write_text_atomic(path, format_amc(motion, skeleton, degrees))


def find_asf_for_amc(amc_path) -> Path | None:
    """The skeleton beside a motion: ``take.asf`` for ``take.amc``, or CMU's ``02.asf`` for ``02_01.amc``."""
    amc_path = Path(amc_path)
    candidates = [amc_path.with_suffix(".asf"), amc_path.with_suffix(".ASF")]
    stem = amc_path.stem
    if "_" in stem:
        subject = stem.split("_", 1)[0]
        candidates += [amc_path.with_name(subject + ".asf"), amc_path.with_name(subject + ".ASF")]
    stripped = stem.rstrip("0123456789").rstrip("_-")
    if stripped and stripped != stem:
        candidates += [amc_path.with_name(stripped + ".asf")]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    asfs = sorted(amc_path.parent.glob("*.asf"))
    return asfs[0] if len(asfs) == 1 else None


def load_motion(amc_path, asf_path=None) -> tuple[Skeleton, Motion]:
    """Read a motion with its skeleton, finding the ASF beside it when not given."""
    amc_path = Path(amc_path)
    if asf_path is None:
        asf_path = find_asf_for_amc(amc_path)
        if asf_path is None:
            raise FileFormatError(
                amc_path,
                "no ASF skeleton found beside it (looked for "
                f"{amc_path.stem}.asf and CMU subject naming); pass one explicitly",
            )
    skeleton = read_asf(asf_path)
    return skeleton, read_amc(amc_path, skeleton)
