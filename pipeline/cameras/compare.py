"""Has a camera moved? The cameras a model was trained with against a calibration.

A model learns silhouettes as its cameras saw them; a camera that has since moved, turned
or zoomed sees the performer differently and the model's poses go wrong without any error.
:func:`check_unmoved` compares each camera's optical centre, optical axis and focal length
(in units of the image width and height, so the two may be at different resolutions) and
refuses a calibration whose cameras changed beyond the tolerances below, or, forced, records
what changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import PipelineError
from .camera import Camera

CENTRE_TOLERANCE_M = 0.05  # optical centre, metres
AXIS_TOLERANCE_DEG = 1.0  # direction of the optical axis, degrees
FOCAL_TOLERANCE = 0.02  # focal length relative to the image size, fraction

TOLERANCES_TEXT = (
    f"a camera centre moved more than {CENTRE_TOLERANCE_M * 100:g} cm, its optical axis turned more than "
    f"{AXIS_TOLERANCE_DEG:g}° or its focal length changed more than {FOCAL_TOLERANCE * 100:g}%"
)


@dataclass(frozen=True)
class CameraChange:
    """How far one camera is from where it was: centre distance (m), axis angle (degrees),
    relative focal length change (the larger of x and y, as a fraction)."""

    camera: str
    centre_m: float
    axis_deg: float
    focal: float

    def beyond(self, centre_m=CENTRE_TOLERANCE_M, axis_deg=AXIS_TOLERANCE_DEG, focal=FOCAL_TOLERANCE) -> list[str]:
        """What changed beyond the tolerances, in words (empty: the camera is where it was)."""
        words = []
        if self.centre_m > centre_m:
            words.append(f"moved {self.centre_m * 100:.1f} cm (limit {centre_m * 100:g} cm)")
        if self.axis_deg > axis_deg:
            words.append(f"turned {self.axis_deg:.2f}° (limit {axis_deg:g}°)")
        if self.focal > focal:
            words.append(f"changed its focal length by {self.focal * 100:.1f}% (limit {focal * 100:g}%)")
        return words

    def to_dict(self) -> dict:
        return {"camera": self.camera, "centre_m": self.centre_m, "axis_deg": self.axis_deg, "focal": self.focal}


def camera_change(recorded: Camera, current: Camera) -> CameraChange:
    """``current`` against ``recorded`` (the same camera, at any resolution)."""
    centre = float(np.linalg.norm(current.centre - recorded.centre))
    # the optical axis in the world is the camera's z row of R
    cosine = float(np.clip(recorded.R[2] @ current.R[2], -1.0, 1.0))
    axis = float(np.degrees(np.arccos(cosine)))
    fx = (current.K[0, 0] / current.width) / (recorded.K[0, 0] / recorded.width)
    fy = (current.K[1, 1] / current.height) / (recorded.K[1, 1] / recorded.height)
    focal = float(max(abs(fx - 1.0), abs(fy - 1.0)))
    return CameraChange(current.name, centre, axis, focal)


def check_unmoved(recorded, current, force: bool = False, what: str = "the model") -> dict:
    """Compare ``current`` cameras with the ``recorded`` ones (same names in the same order; None: nothing
    recorded, no check possible). A camera changed beyond the tolerances is an error naming
    it, unless ``force``. Returns the record for a report: ``status`` ("unchanged",
    "changed", "not checked"), ``tolerances``, ``cameras`` (each camera's change) and
    ``notes`` (warnings in words)."""
    tolerances = {"centre_m": CENTRE_TOLERANCE_M, "axis_deg": AXIS_TOLERANCE_DEG, "focal": FOCAL_TOLERANCE}
    if recorded is None:
        note = (
            f"{what} does not record its cameras (made by an older version): "
            "whether the cameras moved since training was not checked"
        )
        return {"status": "not checked", "tolerances": tolerances, "cameras": [], "notes": [note]}
    names = [c.name for c in recorded]
    if names != [c.name for c in current]:
        raise PipelineError(
            f"{what} records cameras {', '.join(names)}; the calibration gives {', '.join(c.name for c in current)}"
        )
    changes = [camera_change(r, c) for r, c in zip(recorded, current)]
    notes = []
    for change in changes:
        words = change.beyond()
        if not words:
            continue
        line = f"camera {change.camera!r} {', '.join(words)} since {what} was trained"
        if not force:
            raise PipelineError(
                f"{line}; put it back, or render and train a model with this calibration, or give --force"
            )
        notes.append(f"warning: {line}; captured anyway (--force)")
    return {
        "status": "changed" if notes else "unchanged",
        "tolerances": tolerances,
        "cameras": [c.to_dict() for c in changes],
        "notes": notes,
    }
