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
    _ok(
        run_cli(
            "render",
            "--actor",
            root / "actor",
            "--cameras",
            CALIB,
            "--out",
            root / "train",
            "--motion",
            ASSETS / "cmu" / "02_01.amc",
            ASSETS / "cmu" / "charleston1.amc",
            "--frames",
            "1::3",
            "--scale",
            "0.0625",
        )
    )
    # The test take: walk frames between the training ones.
    _ok(
        run_cli(
            "render",
            "--actor",
            root / "actor",
            "--cameras",
            CALIB,
            "--out",
            root / "test",
            "--motion",
            ASSETS / "cmu" / "02_01.amc",
            "--frames",
            "2:300:6",
            "--scale",
            "0.0625",
        )
    )
    _ok(run_cli("train", root / "train", "--out", root / "model", "--k-lle", "12", "--k-gen", "4"))
    return root
