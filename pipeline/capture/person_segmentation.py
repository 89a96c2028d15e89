"""Silhouettes without a background plate: a learned person segmenter.

Background subtraction needs the empty scene, or a performer who moves out of every pixel
at some point; a performer balancing on one spot never does, and then only the moving
limbs come out. A segmenter that has learned what people look like needs neither.

The segmenter is MediaPipe's pose landmarker (BlazePose, ``mediapipe`` 0.10.14), which
ships its models inside its wheel (nothing is downloaded at run time) and gives a per-pixel
person probability with the pose. One tracker runs per camera over the take in frame
order; each follows one person, the one it found first and most clearly, so a bystander
further from the camera is left out (a multi-view carve removes one that is not:
:class:`pipeline.capture.visual_hull.VisualHull`). The probability is thresholded at
``threshold`` and the mask cleaned and flagged like a background-subtraction mask
(:meth:`pipeline.capture.segmentation.BackgroundSegmenter.clean`).

It is trained on photographs of people: the flat-shaded synthetic actor of the training
renders is outside what it knows, and it often misses it (docs/experiments/segmentation.md);
it is for real footage.

``mediapipe`` is optional. Its wheel asks for ``opencv-contrib-python``, which would
replace the headless OpenCV the pipeline uses, so ``make venv`` installs it without its
dependencies and ``requirements.txt`` lists the ones it needs.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import warnings
from pathlib import Path

import cv2
import numpy as np

from ..core import PipelineError
from .segmentation import BackgroundSegmenter, segment_views

MEDIAPIPE_VERSION = "0.10.14"
# one tracker made at a time: making one silences the process's stderr, which two threads
# doing it at once would leave silenced (each restores what it found)
_MAKING = threading.Lock()


def _pose_solution():
    warnings.filterwarnings("ignore", message="SymbolDatabase.GetPrototype", category=UserWarning)
    try:
        # deferred: an optional dependency, large and slow to import, needed only here
        from mediapipe.python.solutions import pose
    except ImportError as error:
        raise PipelineError(
            f"--segmentation person needs mediapipe {MEDIAPIPE_VERSION} "
            f"(`pip install --no-deps mediapipe=={MEDIAPIPE_VERSION}`, which `make venv` does): {error}"
        ) from None
    return pose


def _landmark_model(pose, name: str):
    """Where the wheel keeps BlazePose's ``name`` model (lite, full, heavy)."""
    package = Path(pose.__file__).resolve().parents[2]  # mediapipe/python/solutions/pose.py
    return package / "modules" / "pose_landmark" / f"pose_landmark_{name}.tflite"


@contextlib.contextmanager
def _native_stderr_silenced():
    """File descriptor 2 sent to /dev/null: the graph's start-up notes come from C++ before
    any Python logging setting applies, and would bury the capture's progress lines."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class PersonSegmenter:
    """Per-camera person masks from a learned segmenter.

    Parameters
    ----------
    threshold : person probability above which a pixel is the person. Default 0.5.
    model_complexity : BlazePose's model, 0 (lite), 1 (full) or 2 (heavy); only a model
        whose file the wheel ships is used, since MediaPipe downloads the others at run
        time (0.10.14 ships the full model only). Default 1.
    min_size : the shorter side the image is enlarged to before segmenting, in pixels: the
        detector misses small people. Default 480.
    cleanup : a :class:`BackgroundSegmenter` whose ``clean`` and ``flags`` the masks go
        through (default: its defaults).
    """

    needs_background = False  # for silhouette_stream: nothing to learn before segmenting

    def __init__(self, threshold: float = 0.5, model_complexity: int = 1, min_size: int = 480, cleanup=None):
        self.threshold = threshold
        self.model_complexity = model_complexity
        self.min_size = min_size
        self.cleanup = cleanup

    def _process(self, camera: str, rgb):
        """The camera's tracker run on one RGB frame; the tracker starts on the camera's
        first frame, and its graph says so on stderr, which is silenced then."""
        trackers = self.__dict__.setdefault("trackers_", {})
        if camera in trackers:
            return trackers[camera].process(rgb)
        names = {0: "lite", 1: "full", 2: "heavy"}
        if self.model_complexity not in names:
            raise PipelineError(f"model_complexity must be 0, 1 or 2, not {self.model_complexity}")
        pose = _pose_solution()
        model = _landmark_model(pose, names[self.model_complexity])
        if not model.is_file():
            raise PipelineError(
                f"model_complexity {self.model_complexity} ({names[self.model_complexity]}) needs {model}, which "
                f"this mediapipe wheel does not ship; MediaPipe would download it, which the pipeline never lets "
                f"it do: use the full model (1)"
            )
        with _MAKING, _native_stderr_silenced():
            trackers[camera] = pose.Pose(
                static_image_mode=False,
                model_complexity=int(self.model_complexity),
                enable_segmentation=True,
                smooth_segmentation=True,
            )
            return trackers[camera].process(rgb)

    def probability(self, camera: str, image) -> np.ndarray:
        """Person probability (H, W) float32 of one BGR frame of ``camera``; frames of a
        camera must come in take order (the tracker follows its person)."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] < 3:
            raise PipelineError(f"camera {camera!r}: a person segmenter needs colour frames, got shape {image.shape}")
        height, width = image.shape[:2]
        grow = max(1.0, self.min_size / min(height, width))
        work = image[..., :3]
        if grow > 1.0:
            work = cv2.resize(work, (round(width * grow), round(height * grow)), interpolation=cv2.INTER_LINEAR)
        result = self._process(camera, np.ascontiguousarray(cv2.cvtColor(work, cv2.COLOR_BGR2RGB)))
        if result.segmentation_mask is None:
            return np.zeros((height, width), np.float32)
        prob = np.asarray(result.segmentation_mask, np.float32)
        if prob.shape != (height, width):
            prob = cv2.resize(prob, (width, height), interpolation=cv2.INTER_AREA)
        return prob

    def segment(self, camera: str, image) -> tuple[np.ndarray, list[tuple[str, str]]]:
        """Cleaned mask (uint8 0/255) of one camera frame and its flags."""
        cleanup = self.cleanup or BackgroundSegmenter()
        mask = cleanup.clean(self.probability(camera, image) > self.threshold)
        return mask, cleanup.flags(mask)

    def segment_frame(self, frame: int, images: dict, quality=None) -> dict:
        """Masks {camera: mask or None} for one synchronised frame; flags go to ``quality``."""
        return segment_views(self.segment, frame, images, quality)

    def close(self) -> None:
        for tracker in self.__dict__.pop("trackers_", {}).values():
            tracker.close()
