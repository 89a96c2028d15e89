import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from support import ASSETS, assert_refused, run_bpy, run_cli
from support.motions import random_motion_text, scrambled_skeleton_text

from pipeline.motion.acclaim import read_amc, read_asf
from pipeline.motion.kinematics import forward_kinematics


def read_bvh_positions(path):
    """A small, separate BVH reader: joint origins and End Sites per frame."""
    tokens = open(path).read().split()
    pos = 0
    joints = []  # (name, parent_index, offset, channels)
    ends = []  # (joint_index, offset)
    stack = []

    def take():
        nonlocal pos
        pos += 1
        return tokens[pos - 1]

    assert take() == "HIERARCHY"
    while True:
        tok = take()
        if tok in ("ROOT", "JOINT"):
            name = take()
            assert take() == "{"
            assert take() == "OFFSET"
            offset = np.array([float(take()) for _ in range(3)])
            assert take() == "CHANNELS"
            channels = [take() for _ in range(int(take()))]
            joints.append((name, stack[-1] if stack else -1, offset, channels))
            stack.append(len(joints) - 1)
        elif tok == "End":
            assert take() == "Site" and take() == "{" and take() == "OFFSET"
            ends.append((stack[-1], np.array([float(take()) for _ in range(3)])))
            assert take() == "}"
        elif tok == "}":
            stack.pop()
        elif tok == "MOTION":
            break
    assert take() == "Frames:"
    n = int(take())
    take(), take()
    frame_time = float(take())
    width = sum(len(j[3]) for j in joints)
    data = np.array([float(t) for t in tokens[pos:]]).reshape(n, width)
    out_joints = np.zeros((n, len(joints), 3))
    out_ends = np.zeros((n, len(ends), 3))
    for f in range(n):
        col, rots = 0, []
        for j, (name, parent, offset, channels) in enumerate(joints):
            local = np.eye(3)
            trans = np.zeros(3)
            for ch in channels:
                v = data[f, col]
                col += 1
                if ch.endswith("position"):
                    trans["XYZ".index(ch[0])] = v
                else:
                    local = local @ Rotation.from_euler(ch[0].lower(), v, degrees=True).as_matrix()
            if parent < 0:
                out_joints[f, j] = offset + trans
                rots.append(local)
            else:
                out_joints[f, j] = out_joints[f, parent] + rots[parent] @ offset
                rots.append(rots[parent] @ local)
        for e, (j, offset) in enumerate(ends):
            out_ends[f, e] = out_joints[f, j] + rots[j] @ offset
    return [j[0] for j in joints], [e[0] for e in ends], out_joints, out_ends, frame_time


def _fk(asf, amc):
    skel = read_asf(asf)
    return skel, forward_kinematics(skel, read_amc(amc, skel))


def _check_bvh(tmp_path, asf, amc, scale="metres", factor=1.0):
    out = tmp_path / "o.bvh"
    proc = run_cli("convert", asf, amc, out, "--fps", "60", "--scale", scale)
    assert proc.returncode == 0, proc.stderr
    skel, pose = _fk(asf, amc)
    names, end_parents, joints, ends, frame_time = read_bvh_positions(out)
    assert frame_time == pytest.approx(1 / 60)
    assert set(names) == {"root", *skel.bones}
    for j, name in enumerate(names):
        np.testing.assert_allclose(joints[:, j], pose.starts[:, pose.index(name)] * factor, atol=1e-4 * factor)
    for e, j in enumerate(end_parents):
        leaf = names[j]
        assert not skel.children.get(leaf)
        np.testing.assert_allclose(ends[:, e], pose.ends[:, pose.index(leaf)] * factor, atol=1e-4 * factor)


def test_bvh_reproduces_fk_on_cmu_take(tmp_path):
    _check_bvh(tmp_path, ASSETS / "cmu" / "backflip.asf", ASSETS / "cmu" / "backflip.amc")


def test_bvh_in_inches_on_unseen_skeleton(tmp_path):
    asf_text = scrambled_skeleton_text(ASSETS / "cmu" / "12.asf", 11)
    (tmp_path / "s.asf").write_text(asf_text)
    (tmp_path / "m.amc").write_text(random_motion_text(asf_text, 30, 11))
    _check_bvh(tmp_path, tmp_path / "s.asf", tmp_path / "m.amc", scale="inches", factor=1 / 0.0254)


@pytest.mark.bpy
def test_blender_bvh_importer_reproduces_joint_positions(tmp_path):
    asf, amc = ASSETS / "cmu" / "02.asf", ASSETS / "cmu" / "02_01.amc"
    out = tmp_path / "walk.bvh"
    assert run_cli("convert", asf, amc, out).returncode == 0
    frames = [0, 50, 171, 342]
    got = run_bpy(f"""
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_anim.bvh(filepath={str(out)!r}, global_scale=1.0, frame_start=1,
                        use_fps_scale=False, rotate_mode='NATIVE', axis_forward='-Z', axis_up='Y')
obj = bpy.context.active_object
scene = bpy.context.scene
heads = {{}}
for f in {frames}:
    scene.frame_set(f + 1)
    heads[f] = {{pb.name: list(obj.matrix_world @ pb.head) for pb in obj.pose.bones}}
emit(heads)
""")
    skel, pose = _fk(asf, amc)
    to_blender = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    worst = 0.0
    for f in frames:
        for name, head in got[str(f)].items():
            expected = to_blender @ pose.starts[f, pose.index(name)]
            worst = max(worst, float(np.abs(np.array(head) - expected).max()))
    assert worst < 1e-3


def test_convert_replaces_an_existing_bvh_only_with_overwrite(tmp_path):
    asf, amc, out = ASSETS / "cmu" / "02.asf", ASSETS / "cmu" / "02_01.amc", tmp_path / "walk.bvh"
    out.write_text("my edited BVH")
    assert_refused(run_cli("convert", asf, amc, out), "walk.bvh exists", "--overwrite")
    assert out.read_text() == "my edited BVH"
    assert_refused(run_cli("convert", asf, amc, tmp_path), "is a folder, expected a file")
    assert_refused(run_cli("convert", asf, amc, out, "--fps", "0", "--overwrite"), "argument --fps:")
    assert out.read_text() == "my edited BVH"
    proc = run_cli("convert", asf, amc, out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert out.read_text().startswith("HIERARCHY")


def test_read_bvh_gives_back_the_written_rotations_and_names_a_bad_line(tmp_path):
    from pipeline.core.errors import FileFormatError
    from pipeline.motion import read_bvh, write_bvh
    from pipeline.motion.kinematics import local_rotations

    skel = read_asf(ASSETS / "cmu" / "02.asf")
    motion = read_amc(ASSETS / "cmu" / "02_01.amc", skel).select(np.arange(0, 60, 5))
    write_bvh(skel, motion, tmp_path / "walk.bvh", fps=30)
    bvh = read_bvh(tmp_path / "walk.bvh")
    names, local = local_rotations(skel, motion)
    assert bvh.n_frames == 12 and bvh.frame_time == pytest.approx(1 / 30) and set(bvh.names) == set(names)
    for j, name in enumerate(names):
        np.testing.assert_allclose(bvh.local_rotations(name), local[:, j], atol=1e-5)
    lines = (tmp_path / "walk.bvh").read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if "CHANNELS 3" in line)
    lines[at] = lines[at].replace("Zrotation", "Wrotation")
    (tmp_path / "bad.bvh").write_text("\n".join(lines))
    with pytest.raises(FileFormatError, match=rf"bad\.bvh:{at + 1}: joint '.*': unknown channel 'Wrotation'"):
        read_bvh(tmp_path / "bad.bvh")
    (tmp_path / "short.bvh").write_text("\n".join(lines[:-3]).replace("Wrotation", "Zrotation"))
    with pytest.raises(FileFormatError, match="short.bvh: the motion holds"):
        read_bvh(tmp_path / "short.bvh")
