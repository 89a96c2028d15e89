import json
import math

import numpy as np
import pytest
from support import ASSETS, run_cli

from pipeline.core.errors import PipelineError
from pipeline.motion.acclaim import read_amc, read_asf, write_amc
from pipeline.motion.metrics import MAJOR_BONES, evaluate_motions

ASF = ASSETS / "cmu" / "02.asf"
AMC = ASSETS / "cmu" / "02_01.amc"


def _walk():
    skel = read_asf(ASF)
    return skel, read_amc(AMC, skel)


def test_identical_motions_score_zero():
    skel, motion = _walk()
    report = evaluate_motions(skel, motion, motion)
    assert report["bone_axis_deg"] == pytest.approx(0, abs=1e-6)
    assert report["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert report["frames"] == 343
    assert set(report["per_bone"]) == set(MAJOR_BONES)


def test_bending_one_knee_gives_that_angle_on_that_bone_and_its_children():
    skel, motion = _walk()
    bent = motion.select(np.arange(motion.n_frames))
    bent.channels["ltibia"][:, 0] += math.radians(30)
    report = evaluate_motions(skel, motion, bent)
    per = report["per_bone"]
    assert per["ltibia"]["bone_axis_deg"] == pytest.approx(30, abs=1e-6)
    assert per["lfemur"]["bone_axis_deg"] == pytest.approx(0, abs=1e-6)
    assert per["lfoot"]["bone_axis_deg"] > 5
    assert report["bone_axis_deg"] == pytest.approx(np.mean([v["bone_axis_deg"] for v in per.values()]))
    # Only the shin and foot ends move: the knee stays where it was.
    assert per["lfemur"]["mpjpe_mm"] == pytest.approx(0, abs=1e-6)
    assert per["ltibia"]["mpjpe_mm"] > 100


def test_root_translation_does_not_count_in_mpjpe():
    skel, motion = _walk()
    moved = motion.select(np.arange(motion.n_frames))
    moved.channels["root"][:, :3] += 40.0
    report = evaluate_motions(skel, motion, moved)
    assert report["mpjpe_mm"] == pytest.approx(0, abs=1e-6)


def test_frame_mismatch_is_an_error_unless_aligned():
    skel, motion = _walk()
    part = motion.select(np.arange(10, 60))
    with pytest.raises(PipelineError, match="--align"):
        evaluate_motions(skel, motion, part)
    report = evaluate_motions(skel, motion, part, align="intersect")
    assert report["frames"] == 50 and report["bone_axis_deg"] == pytest.approx(0, abs=1e-6)
    shifted = evaluate_motions(skel, motion, part, align="index")
    assert shifted["frames"] == 50 and shifted["bone_axis_deg"] > 0.5


def test_evaluate_cli_prints_json(tmp_path):
    skel, motion = _walk()
    est = motion.select(np.arange(motion.n_frames))
    est.channels["rhumerus"][:, 2] += math.radians(10)
    write_amc(est, skel, tmp_path / "est.amc")
    proc = run_cli("evaluate", "--asf", ASF, AMC, tmp_path / "est.amc", "--bones", "rhumerus", "lfemur")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert report["frames"] == 343
    assert set(report["per_bone"]) == {"rhumerus", "lfemur"}
    assert 0 < report["per_bone"]["rhumerus"]["bone_axis_deg"] <= 10 + 1e-6
    assert report["per_bone"]["lfemur"]["bone_axis_deg"] == pytest.approx(0, abs=1e-6)
    proc = run_cli("evaluate", "--asf", ASF, AMC, tmp_path / "est.amc", "--bones", "tail")
    assert proc.returncode == 2 and "'tail'" in proc.stderr and "Traceback" not in proc.stderr


def test_every_verb_has_help():
    for verb in ("convert", "evaluate"):
        proc = run_cli(verb, "--help")
        assert proc.returncode == 0 and "usage:" in proc.stdout
