"""``python -m pipeline actor build``: the actor directory, its consistency, an unseen actor,
bone heat, and bad inputs that must fail clearly without leaving a partial ACTOR_DIR."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import ASSETS, assert_refused, run_bpy, run_cli, users_folder

from pipeline.actor.build import load_actor
from pipeline.core import made_by
from pipeline.motion.acclaim import read_amc, read_asf
from pipeline.motion.kinematics import forward_kinematics
from pipeline.scan.body_variants import GROUND_TRUTH_NAMES, load_actor_mesh, unseen_actor
from pipeline.scan.pointcloud import write_obj

TEMPLATE = ASSETS / "cmu" / "02.asf"


def _truth_in_report_frame(report, truth):
    frame = report["frame"]
    rotation = np.array([frame["left"], frame["up"], frame["front"]])
    return {
        ours: (np.asarray(truth[theirs]) - frame["origin"]) @ rotation.T for ours, theirs in GROUND_TRUTH_NAMES.items()
    }


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("build") / "male_actor"
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        ASSETS / "actors" / "male.obj",
        "--asf",
        TEMPLATE,
        "--out",
        out,
        "--weights",
        "envelope",
    )
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_actor_directory_is_complete_and_consistent(built):
    out, proc = built
    for name in ("actor.asf", "bind.amc", "mesh.obj", "weights.npz", "actor.blend", "fit_report.json"):
        assert (out / name).is_file(), name
    assert "bind pose" in proc.stdout and "weights: envelope" in proc.stdout
    report = json.loads((out / "fit_report.json").read_text())
    # the bind pose is a gentle turn of every bone from the rest: the skin unposes exactly
    assert report["rest_pose"]["degenerate_vertices"] == 0
    assert report["rest_pose"]["bind_rebuild_max_error_m"] < 1e-5
    skeleton = read_asf(out / "actor.asf")
    template = read_asf(TEMPLATE)
    assert list(skeleton.bones) == list(template.bones)
    pose = forward_kinematics(skeleton, read_amc(out / "bind.amc", skeleton))
    lm = {k: np.array(v) for k, v in report["landmarks_m"].items()}
    # FK of actor.asf + bind.amc lands on the joints, in mesh.obj's coordinates
    for bone, joint in (
        ("lfemur", "lknee"),
        ("rtibia", "rankle"),
        ("lhumerus", "lelbow"),
        ("rradius", "rwrist"),
        ("thorax", "neck"),
        ("upperneck", "head"),
        ("lclavicle", "lshoulder"),
        ("rhipjoint", "rhip"),
    ):
        assert np.linalg.norm(pose.ends[0, pose.index(bone)] - lm[joint]) < 1e-4, bone
    actor = load_actor(out)
    assert abs(actor.vertices[:, 1].min()) < 1e-6  # floor at y = 0, Y up
    assert actor.vertices[:, 1].max() == pytest.approx(report["height_m"], abs=1e-3)
    # the root sits at the pelvis, between and above the hips
    hips = 0.5 * (lm["lhip"] + lm["rhip"])
    root = pose.starts[0, 0]
    assert abs(root[0] - hips[0]) < 0.02 and 0 <= root[1] - hips[1] < 0.15
    _, _, truth = load_actor_mesh("male")
    gt = _truth_in_report_frame(report, truth)
    errors = [np.linalg.norm(lm[k] - gt[k]) for k in gt]
    assert np.mean(errors) < 0.03


def test_unseen_actor_through_the_cli(tmp_path):
    vertices, faces, truth = unseen_actor("male", yaw_deg=110.0, leg_factor=1.1, scale=(0.95, 1.04, 1.1))
    write_obj(tmp_path / "unseen.obj", vertices, faces)
    out = tmp_path / "actor"
    proc = run_cli("actor", "build", "--mesh", tmp_path / "unseen.obj", "--asf", TEMPLATE, "--out", out, "--no-blend")
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "fit_report.json").read_text())
    assert np.allclose(report["frame"]["up"], [0, 0, 1], atol=1e-6)  # Z-up detected
    assert report["rest_pose"]["degenerate_vertices"] == 0
    gt = _truth_in_report_frame(report, truth)
    lm = report["landmarks_m"]
    errors = {k: float(np.linalg.norm(np.array(lm[k]) - gt[k])) for k in gt}
    assert np.mean(list(errors.values())) < 0.03, errors
    mesh = load_actor(out).vertices
    assert np.ptp(mesh[:, 1]) > np.ptp(mesh[:, 0])  # stood up: Y is the tall axis now


@pytest.mark.bpy
def test_bone_heat_weights(tmp_path):
    out = tmp_path / "actor"
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        ASSETS / "actors" / "female.obj",
        "--asf",
        TEMPLATE,
        "--out",
        out,
        "--weights",
        "heat",
        "--no-blend",
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads((out / "fit_report.json").read_text())
    assert report["weights"]["method"] == "heat"
    assert report["weights"]["fallback"] == "none"
    actor = load_actor(out)
    assert np.allclose(actor.weights.sum(axis=1), 1, atol=1e-5)
    assert (actor.weights[:, actor.bone_names.index("lradius")] > 0.5).sum() > 100


def _flat_mesh(path):
    g = np.stack(np.meshgrid(np.linspace(0, 0.5, 30), np.linspace(0, 1.7, 60)), -1).reshape(-1, 2)
    vertices = np.c_[g, np.zeros(len(g))]
    idx = np.arange(30 * 60).reshape(60, 30)
    quads = np.stack([idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:]], -1).reshape(-1, 3)
    write_obj(path, vertices, quads)


def _bad_inputs(tmp_path, case):
    if case == "empty_cloud":
        (tmp_path / "scan.xyz").write_text("")
        return ["--points", tmp_path / "scan.xyz"]
    if case == "tiny_cloud":
        (tmp_path / "scan.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 1 1\n")
        return ["--points", tmp_path / "scan.xyz"]
    if case == "nan":
        lines = (ASSETS / "actors" / "female.obj").read_text().splitlines()
        first = next(i for i, line in enumerate(lines) if line.startswith("v "))
        lines[first] = "v nan 0.5 0.1"
        (tmp_path / "nan.obj").write_text("\n".join(lines))
        return ["--mesh", tmp_path / "nan.obj"]
    if case == "flat":
        _flat_mesh(tmp_path / "flat.obj")
        return ["--mesh", tmp_path / "flat.obj"]
    if case == "lying":
        vertices, faces, _ = load_actor_mesh("female")
        write_obj(tmp_path / "lying.obj", vertices[:, [1, 2, 0]], faces)  # long axis → X
        return ["--mesh", tmp_path / "lying.obj"]
    if case == "lying_given_up":
        vertices, faces, _ = load_actor_mesh("female")
        write_obj(tmp_path / "lying.obj", vertices[:, [0, 2, 1]], faces)  # long axis → Z
        return ["--mesh", tmp_path / "lying.obj", "--up", "+Y"]
    raise AssertionError(case)


@pytest.mark.parametrize(
    "case,message",
    [
        ("empty_cloud", "points"),
        ("tiny_cloud", "points"),
        ("nan", "NaN"),
        ("flat", "plane"),
        ("lying", "lying down"),
        ("lying_given_up", "lying down"),
        ("template", "ltibia"),
    ],
)
def test_bad_input_fails_clearly_without_partial_output(tmp_path, case, message):
    asf = TEMPLATE
    if case == "template":
        text = TEMPLATE.read_text()
        start = text.index("name ltibia")
        begin = text.rindex("begin", 0, start)
        end = text.index("end", start) + 3
        text = text[:begin] + text[end:]
        text = text.replace("    lfemur ltibia\n", "").replace("    ltibia lfoot\n", "    lfemur lfoot\n")
        asf = tmp_path / "broken.asf"
        asf.write_text(text)
        args = ["--mesh", ASSETS / "actors" / "female.obj"]
    else:
        args = _bad_inputs(tmp_path, case)
    out = tmp_path / "actor"
    proc = run_cli("actor", "build", *args, "--asf", asf, "--out", out, "--no-blend")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "error:" in proc.stderr and "Traceback" not in proc.stderr
    assert message.lower() in proc.stderr.lower(), proc.stderr
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".actor")]


def test_failed_rebuild_keeps_the_old_actor(tmp_path):
    out = tmp_path / "actor"
    out.mkdir()
    (out / "keep.txt").write_text("previous actor")
    _flat_mesh(tmp_path / "flat.obj")
    proc = run_cli("actor", "build", "--mesh", tmp_path / "flat.obj", "--asf", TEMPLATE, "--out", out, "--no-blend")
    assert proc.returncode == 2
    assert (out / "keep.txt").read_text() == "previous actor"


def test_build_keeps_the_users_folder_and_replaces_its_own_actor_only_with_overwrite(tmp_path):
    args = ("actor", "build", "--mesh", ASSETS / "actors" / "female.obj", "--asf", TEMPLATE, "--no-blend")
    args += ("--weights", "envelope")
    mine = users_folder(tmp_path / "mine")
    assert_refused(run_cli(*args, "--out", mine), str(mine), "not made by 'actor build'", "remove it yourself")
    assert_refused(run_cli(*args, "--out", mine, "--overwrite"), "remove it yourself")
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]

    out = tmp_path / "actor"
    out.mkdir()  # an empty folder is accepted
    proc = run_cli(*args, "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert made_by(out) == "actor build"
    (out / "scene.blend").write_bytes(b"BLENDER-v405")  # the user's work saved into the actor folder
    assert_refused(run_cli(*args, "--out", out), "earlier 'actor build' output", "--overwrite")
    assert (out / "scene.blend").exists()
    proc = run_cli(*args, "--out", out, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert not (out / "scene.blend").exists() and (out / "fit_report.json").is_file()

    (tmp_path / "actor.txt").write_text("a file")
    assert_refused(run_cli(*args, "--out", tmp_path / "actor.txt"), "is a file, expected a folder")
    assert_refused(run_cli(*args, "--out", tmp_path / "x", "--max-faces", "10"), "argument --max-faces:")
    assert not (tmp_path / "x").exists()


@pytest.mark.bpy
def test_blender_build_actor_and_point_cloud_operators(tmp_path):
    from pipeline.scan.pointcloud import write_ply

    vertices, faces, _ = load_actor_mesh("female")
    write_ply(tmp_path / "cloud.ply", vertices[::10])
    out = tmp_path / "actor"
    users_folder(tmp_path / "mine")
    result = run_bpy(f"""
        import numpy as np
        import blender_addon
        from blender_addon import actor_blender
        from pipeline.scan.pointcloud import read_mesh
        from pipeline.motion.armature_pose import ASF_TO_BLENDER as A
        blender_addon.register()
        assert bpy.ops.import_mesh.point_cloud(filepath={str(tmp_path / "cloud.ply")!r}, up_axis='+Y') == {{'FINISHED'}}
        cloud = bpy.context.active_object
        zs = [v.co.z for v in cloud.data.vertices]
        cloud_info = [len(cloud.data.vertices), len(cloud.data.polygons), max(zs) - min(zs)]
        v, f = read_mesh({str(ASSETS / "actors" / "female.obj")!r})
        body = actor_blender.mesh_object('scan', v @ A.T, f)
        for o in bpy.context.view_layer.objects.selected:
            o.select_set(False)
        bpy.context.view_layer.objects.active = body
        body.select_set(True)
        status = bpy.ops.mocap.build_actor(asf_path={str(TEMPLATE)!r}, directory={str(out)!r})
        rig = bpy.context.active_object
        skin = [o for o in rig.children if o.type == 'MESH'][0]
        bpy.context.scene.frame_set(1)
        built = read_mesh({str(out / "mesh.obj")!r})[0] @ A.T
        err = float(np.abs(actor_blender.evaluated_vertices(skin) - built).max())
        flat = actor_blender.mesh_object('flat', [[0, 0, 0], [1, 0, 0], [0, 1, 0]] * 200, [[0, 1, 2]])
        bpy.context.view_layer.objects.active = flat
        try:  # in background mode an ERROR report surfaces as RuntimeError
            failed = str(bpy.ops.mocap.build_actor(asf_path={str(TEMPLATE)!r}, directory={str(tmp_path / "bad")!r}))
        except RuntimeError as exc:
            failed = str(exc)
        refused = []
        for folder, overwrite in (({str(out)!r}, False), ({str(tmp_path / "mine")!r}, True)):
            try:
                refused.append(str(bpy.ops.mocap.build_actor(asf_path={str(TEMPLATE)!r}, directory=folder,
                                                             overwrite=overwrite)))
            except RuntimeError as exc:
                refused.append(str(exc))
        emit({{"cloud": cloud_info, "status": list(status), "rig": rig.type, "groups": len(skin.vertex_groups),
               "err": err, "failed": failed, "action": rig.animation_data.action.name, "refused": refused}})
    """)
    assert result["cloud"][0] == len(vertices[::10]) and result["cloud"][1] == 0
    assert result["cloud"][2] > 1.5  # the Y-up file's 1.6 m height is along Blender's Z
    assert result["status"] == ["FINISHED"] and result["rig"] == "ARMATURE"
    assert result["groups"] >= 20 and result["err"] < 1e-3
    assert result["action"] == "actor_bind"
    assert "plane" in result["failed"]
    assert not (tmp_path / "bad").exists()
    # the actor folder's rule, checked by the operator before it starts: its own actor needs
    # Overwrite, a folder of the user's is never replaced
    assert "earlier 'actor build' output; to replace it tick Overwrite" in result["refused"][0]
    assert "not made by 'actor build'" in result["refused"][1]
    assert (tmp_path / "mine" / "notes.txt").read_text() == "my notes"


@pytest.mark.bpy
def test_bone_heat_falls_back_to_envelope_on_a_non_manifold_scan(tmp_path):
    vertices, faces, _ = load_actor_mesh("female")
    keep = np.random.default_rng(0).random(len(faces)) > 0.3  # holes, and every triangle loose
    soup = vertices[faces[keep].reshape(-1)]
    write_obj(tmp_path / "soup.obj", soup, np.arange(len(soup)).reshape(-1, 3))
    out = tmp_path / "actor"
    proc = run_cli(
        "actor",
        "build",
        "--mesh",
        tmp_path / "soup.obj",
        "--asf",
        TEMPLATE,
        "--out",
        out,
        "--weights",
        "heat",
        "--no-blend",
    )
    assert proc.returncode == 0, proc.stderr
    assert "fallback envelope" in proc.stdout
    report = json.loads((out / "fit_report.json").read_text())
    assert report["weights"]["unweighted_vertices"] > 0 and report["weights"]["empty_groups"]
    weights = load_actor(out).weights
    assert np.allclose(weights.sum(axis=1), 1, atol=1e-5)  # every vertex weighted anyway
