"""The capture tests' shared model: a small actor, a rig at 1/16 scale, a model trained on
a walk and a dance, and a held-out take of the walk (frames between the training ones)."""

import pytest
from support import ASSETS, run_cli

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"


def _ok(proc):
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture")
    _ok(
        run_cli(
            "actor",
            "build",
            "--mesh",
            ASSETS / "actors" / "female.obj",
            "--asf",
            ASSETS / "cmu" / "02.asf",
            "--out",
            root / "actor",
        )
    )
    walk = ASSETS / "cmu" / "02_01.amc"

    def render(name, frames, *motions):
        args = ["--actor", root / "actor", "--cameras", CALIB, "--out", root / name, "--frames", frames]
        _ok(run_cli("render", *args, "--motion", *motions, "--scale", "0.0625"))

    render("train", "1::3", walk, ASSETS / "cmu" / "charleston1.amc")
    render("test", "2:300:6", walk)  # the test take: walk frames between the training ones
    _ok(run_cli("train", root / "train", "--out", root / "model", "--k-lle", "12", "--k-gen", "4"))
    return root
