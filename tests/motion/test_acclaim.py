import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import ASSETS, run_cli

from pipeline.core.errors import FileFormatError
from pipeline.motion.acclaim import find_asf_for_amc, format_amc, load_motion, read_amc, read_asf, write_amc, write_asf

TAKES = [
    ("02.asf", "02_01.amc"),
    ("backflip.asf", "backflip.amc"),
    ("charleston.asf", "charleston1.amc"),
    ("pirouette.asf", "pirouette.amc"),
]


def test_reads_cmu_skeleton_fully():
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    assert skel.length_unit == pytest.approx(0.45)
    assert skel.angle_unit == "deg"
    assert skel.scale == pytest.approx(0.0254 / 0.45)
    assert skel.root.order == ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert len(skel.bones) == 30
    femur = skel.bones["lfemur"]
    assert femur.dofs == ["rx", "ry", "rz"]
    assert femur.limits[0] == pytest.approx((math.radians(-160), math.radians(20)))
    assert femur.axis == pytest.approx([0, 0, math.radians(20)])
    assert skel.bones["ltibia"].dofs == ["rx"]
    assert skel.children["root"] == ["lhipjoint", "rhipjoint", "lowerback"]
    order = skel.topological_order()
    assert order.index("lfemur") > order.index("lhipjoint")


@pytest.mark.parametrize("asf,amc", TAKES)
def test_round_trip_reproduces_every_value(tmp_path, asf, amc):
    skel = read_asf(ASSETS / "cmu" / asf)
    motion = read_amc(ASSETS / "cmu" / amc, skel)
    write_asf(skel, tmp_path / "s.asf")
    skel2 = read_asf(tmp_path / "s.asf")
    write_amc(motion, skel2, tmp_path / "m.amc")
    motion2 = read_amc(tmp_path / "m.amc", skel2)
    for name, bone in skel.bones.items():
        other = skel2.bones[name]
        np.testing.assert_allclose(other.direction, bone.direction, atol=1e-6)
        assert other.length == pytest.approx(bone.length, abs=1e-6)
        np.testing.assert_allclose(other.axis, bone.axis, atol=1e-6)
        assert other.dofs == bone.dofs and other.axis_order == bone.axis_order
        np.testing.assert_allclose(np.array(other.limits).ravel(), np.array(bone.limits).ravel(), atol=1e-6)
    assert skel2.children == skel.children
    np.testing.assert_array_equal(motion2.frame_ids, motion.frame_ids)
    for name in motion.channels:
        np.testing.assert_allclose(motion2.channels[name], motion.channels[name], atol=1e-6)


def test_amc_in_radians_with_crlf_tabs_comments_and_any_bone_order(tmp_path):
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    motion = read_amc(ASSETS / "cmu" / "02_01.amc", skel).select(np.arange(5))
    text = format_amc(motion, skel, degrees=False)
    blocks = re.split(r"\n(?=\d+\n)", text)
    header, frames = blocks[0], blocks[1:]
    shuffled = []
    rng = np.random.default_rng(3)
    for block in frames:
        lines = block.strip().split("\n")
        body = lines[1:]
        rng.shuffle(body)
        shuffled.append("\n".join([lines[0]] + [ln.replace(" ", "\t", 1) + "  # note" for ln in body]))
    (tmp_path / "r.amc").write_bytes(
        ("# a comment\n" + "\n".join(header.split("\n")[1:]) + "\n" + "\n".join(shuffled) + "\n")
        .replace("\n", "\r\n")
        .encode()
    )
    again = read_amc(tmp_path / "r.amc", skel)
    for name in motion.channels:
        np.testing.assert_allclose(again.channels[name], motion.channels[name], atol=1e-9)


def test_asf_in_radians_with_custom_orders_and_translation_channels(tmp_path):
    text = """# hand written
:version 1.10
:name test
:units
  mass 2.0
  length 1.0
  angle rad
:root
  order RZ TX TY TZ RX RY
  axis ZXY
  position 0 1 0
  orientation 0.1 0.2 0.3
:bonedata
  begin
    id 1
    name a
    direction 0 1 0
    length 2
    axis 0.5 0 0.25 YZX
    dof rz tx rx l
    limits (-1 1)
           (-3 3)
           (-inf inf)
           (0 1)
  end
  begin
    id 2
    name b
    direction 1 0 0
    length 1
    axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a
    a b
  end
"""
    (tmp_path / "t.asf").write_text(text)
    skel = read_asf(tmp_path / "t.asf")
    assert skel.root.order == ["rz", "tx", "ty", "tz", "rx", "ry"]
    assert skel.root.axis_order == "ZXY"
    assert skel.bones["a"].dofs == ["rz", "tx", "rx", "l"]
    assert skel.bones["a"].rotation_order == "ZX"
    assert skel.bones["a"].limits[2] == (-math.inf, math.inf)
    assert skel.bones["a"].axis == pytest.approx([0.5, 0, 0.25])
    write_asf(skel, tmp_path / "u.asf")
    again = read_asf(tmp_path / "u.asf")
    assert again.bones["a"].limits == skel.bones["a"].limits
    assert again.root.orientation == pytest.approx(skel.root.orientation)


def test_finds_asf_by_cmu_naming(tmp_path):
    (tmp_path / "07.asf").write_text("x")
    (tmp_path / "07_03.amc").write_text("x")
    (tmp_path / "take.asf").write_text("x")
    (tmp_path / "take.amc").write_text("x")
    assert find_asf_for_amc(tmp_path / "07_03.amc") == tmp_path / "07.asf"
    assert find_asf_for_amc(tmp_path / "take.amc") == tmp_path / "take.asf"
    skel, motion = load_motion(ASSETS / "cmu" / "02_01.amc")
    assert motion.n_frames == 343 and "lfemur" in skel.bones


# ----------------------------------------------------------------------------- bad files

ASF_TEXT = (ASSETS / "cmu" / "02.asf").read_text()
AMC_TEXT = (ASSETS / "cmu" / "02_01.amc").read_text()


def _asf_error(tmp_path, text):
    (tmp_path / "bad.asf").write_text(text)
    with pytest.raises(FileFormatError) as info:
        read_asf(tmp_path / "bad.asf")
    assert "bad.asf" in str(info.value)
    return info.value


def _amc_error(tmp_path, text):
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    (tmp_path / "bad.amc").write_text(text)
    with pytest.raises(FileFormatError) as info:
        read_amc(tmp_path / "bad.amc", skel)
    assert "bad.amc" in str(info.value)
    return info.value


def _line_of(text, needle):
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def test_unknown_bone_in_hierarchy(tmp_path):
    text = ASF_TEXT.replace("lfemur ltibia", "lfemur lshin")
    err = _asf_error(tmp_path, text)
    assert "lshin" in err.reason and err.line == _line_of(text, "lfemur lshin")


def test_cycle_in_hierarchy(tmp_path):
    text = ASF_TEXT.replace("  root lhipjoint rhipjoint lowerback", "  root rhipjoint lowerback\n  ltoes lhipjoint")
    err = _asf_error(tmp_path, text)
    assert "cycle" in err.reason


def test_duplicate_bone(tmp_path):
    text = ASF_TEXT.replace("name rfemur", "name lfemur")
    err = _asf_error(tmp_path, text)
    assert "duplicate bone 'lfemur'" in err.reason


def test_missing_section(tmp_path):
    text = ASF_TEXT.split(":hierarchy")[0]
    err = _asf_error(tmp_path, text)
    assert ":hierarchy" in err.reason


def test_non_numeric_value_in_asf(tmp_path):
    text = ASF_TEXT.replace("length 7.59371", "length seven")
    err = _asf_error(tmp_path, text)
    assert "'seven'" in err.reason and err.line == _line_of(text, "length seven")


def test_unknown_bone_in_amc(tmp_path):
    text = AMC_TEXT.replace("\nlradius ", "\nlforearm ", 1)
    err = _amc_error(tmp_path, text)
    assert "lforearm" in err.reason and err.line == _line_of(text, "lforearm")


def test_wrong_value_count_in_amc(tmp_path):
    text = AMC_TEXT.replace("ltibia 22.3977", "ltibia 22.3977 1.0", 1)
    err = _amc_error(tmp_path, text)
    assert "ltibia" in err.reason and "2 values" in err.reason and "needs 1" in err.reason
    assert err.line == _line_of(text, "ltibia 22.3977 1.0")


def test_non_numeric_value_in_amc(tmp_path):
    text = AMC_TEXT.replace("rradius 46.2257", "rradius 46.2x57", 1)
    err = _amc_error(tmp_path, text)
    assert "'46.2x57'" in err.reason and err.line == _line_of(text, "46.2x57")


def test_amc_without_frames(tmp_path):
    err = _amc_error(tmp_path, ":FULLY-SPECIFIED\n:DEGREES\n")
    assert "no frames" in err.reason


def test_cli_reports_bad_file_without_traceback(tmp_path):
    (tmp_path / "bad.asf").write_text(ASF_TEXT.replace("name rfemur", "name lfemur"))
    proc = run_cli("convert", tmp_path / "bad.asf", ASSETS / "cmu" / "02_01.amc", tmp_path / "o.bvh")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "bad.asf" in proc.stderr and "duplicate bone" in proc.stderr
    assert not (tmp_path / "o.bvh").exists()
    proc = run_cli("convert", tmp_path / "missing.asf", ASSETS / "cmu" / "02_01.amc", tmp_path / "o.bvh")
    assert proc.returncode == 2 and "missing.asf" in proc.stderr and "Traceback" not in proc.stderr


# ----------------------------------------------------------------------------- fuzzing

_mutation = st.tuples(
    st.sampled_from(["delete", "duplicate", "replace_token", "insert_text", "truncate", "swap"]),
    st.integers(min_value=0, max_value=10**6),
    st.one_of(
        st.text(alphabet="0123456789-.eE+ ()abcxyz:#\t\n", max_size=8),
        st.sampled_from(
            [
                "inf",
                "-inf",
                "nan",
                "1e400",
                "0 0 0",
                "begin",
                "end",
                ":root",
                "root",
                "lfemur",
                "XYZ",
                "XXY",
                "dof rx",
                "limits (1 0)",
                "\x00",
            ]
        ),
    ),
)


def _mutate(text, mutations):
    lines = text.splitlines()
    for kind, pos, junk in mutations:
        if not lines:
            break
        i = pos % len(lines)
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, lines[i])
        elif kind == "replace_token":
            tokens = lines[i].split()
            if tokens:
                tokens[pos % len(tokens)] = junk
                lines[i] = " ".join(tokens)
        elif kind == "insert_text":
            cut = pos % (len(lines[i]) + 1)
            lines[i] = lines[i][:cut] + junk + lines[i][cut:]
        elif kind == "truncate":
            lines = lines[: i + 1]
        elif kind == "swap":
            j = (pos // 7) % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
    return "\n".join(lines) + "\n"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_mutation, min_size=1, max_size=4))
def test_asf_reader_raises_only_its_own_error(tmp_path, mutations):
    path = tmp_path / "fuzz.asf"
    path.write_text(_mutate(ASF_TEXT, mutations))
    try:
        read_asf(path)
    except FileFormatError as exc:
        assert "fuzz.asf" in str(exc)


_SHORT_AMC = "\n".join(AMC_TEXT.splitlines()[: 3 + 30 * 3]) + "\n"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_mutation, min_size=1, max_size=4))
def test_amc_reader_raises_only_its_own_error(tmp_path, mutations):
    skel = read_asf(ASSETS / "cmu" / "02.asf")
    path = tmp_path / "fuzz.amc"
    path.write_text(_mutate(_SHORT_AMC, mutations))
    try:
        motion = read_amc(path, skel)
    except FileFormatError as exc:
        assert "fuzz.amc" in str(exc)
    else:
        assert all(np.all(np.isfinite(v)) for v in motion.channels.values())
