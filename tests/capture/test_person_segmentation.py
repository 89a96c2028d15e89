"""The learned person segmenter on the bundled real footage: four calibrated cameras in a
cluttered lab, no clean plate, a bystander standing in two views."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from support import ASSETS

from pipeline.cameras.calibration import load_calibration
from pipeline.capture.footage import open_videos
from pipeline.capture.person_segmentation import PersonSegmenter
from pipeline.capture.segmentation import iou
from pipeline.capture.visual_hull import VisualHull
from pipeline.core.errors import PipelineError

REAL = ASSETS / "real" / "pose2sim_demo"


@pytest.fixture(scope="module")
def real_masks():
    cams = load_calibration(ASSETS / "calib" / "pose2sim_Calib.qca.txt")
    footage = open_videos(
        cams,
        {c.name: REAL / "balancing" / f"{c.name}.mp4" for c in cams},
        scale=0.25,
        references={c.name: REAL / "static" / f"{c.name}.mp4" for c in cams},
    )
    segmenter = PersonSegmenter()
    frames = []
    for frame, images in footage.frames(limit=60):
        if frame % 6 == 0:  # the trackers see every frame; a tenth are checked
            frames.append((frame, segmenter.segment_frame(frame, images, footage.quality)))
        else:
            segmenter.segment_frame(frame, images)
    segmenter.close()
    return footage, frames


def test_the_performer_is_found_in_every_camera_and_the_views_agree(real_masks):
    footage, frames = real_masks
    hull = VisualHull(footage.cameras)
    for frame, masks in frames:
        assert all(m is not None and not footage.quality.has(frame, n, "empty") for n, m in masks.items())
        heights = [np.ptp(np.nonzero(m.any(axis=1))[0]) / m.shape[0] for m in masks.values()]
        assert min(heights) > 0.3, (frame, heights)  # the whole standing person, not a limb
        cut, failed = hull.consistent(masks)
        assert not failed, (frame, failed)
        # what every other camera agrees on is nearly all of each view's silhouette
        assert min(iou(masks[n], cut[n]) for n in masks) > 0.9, frame


def test_the_bystander_is_left_out(real_masks):
    """cam01's bystander stands at the far left of its image, in its upper half (at 1/4
    scale, columns 0–30, rows 50–175), where the performer's limbs do not reach."""
    _, frames = real_masks
    for frame, masks in frames:
        assert not masks["cam01"][50:175, :30].any(), frame


def test_a_model_that_would_be_downloaded_is_refused():
    """mediapipe 0.10.14's wheel ships the full pose model only: asking for the lite or the
    heavy one is refused, naming the missing file, and nothing is fetched."""
    wheel = Path(importlib.util.find_spec("mediapipe").origin).parent / "modules" / "pose_landmark"
    assert (wheel / "pose_landmark_full.tflite").is_file()
    for complexity, name in ((0, "lite"), (2, "heavy")):
        model = wheel / f"pose_landmark_{name}.tflite"
        assert not model.exists()
        with pytest.raises(PipelineError, match=f"pose_landmark_{name}.tflite"):
            PersonSegmenter(model_complexity=complexity).segment("cam", np.zeros((64, 48, 3), np.uint8))
        assert not model.exists()
    with pytest.raises(PipelineError, match="model_complexity"):
        PersonSegmenter(model_complexity=3).segment("cam", np.zeros((64, 48, 3), np.uint8))
    with pytest.raises(PipelineError, match="colour"):
        PersonSegmenter().segment("cam", np.zeros((64, 48), np.uint8))
