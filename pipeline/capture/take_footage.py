"""Where a captured take's footage and masks are, frame by frame: what a viewer needs to
show them behind the take (the add-on's camera background images).

A take folder says it all: ``quality.json`` records each camera's footage (its file or
folder, its offset, the take's number of its first frame) and ``masks/<camera>/`` holds
the silhouettes the capture segmented, named by the take's frame numbers. A source is
either a video (frame k of the file is take frame ``take_frame + k``) or a numbered image
sequence (the file numbered ``file_first + k`` is take frame ``take_frame + k``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..cameras import blender_camera_parameters
from ..core import FileFormatError, PipelineError
from .footage import IMAGE_SUFFIXES, frame_number_of


def mask_path(masks_dir, camera: str, frame: int) -> Path:
    """Where a take keeps ``camera``'s mask of take frame ``frame``:
    ``TAKE_DIR/masks/<camera>/<frame>.png``, the number in six digits."""
    return Path(masks_dir) / camera / f"{int(frame):06d}.png"


@dataclass(frozen=True)
class TakeSource:
    """One camera's frames to show: a video or the first file of an image sequence."""

    camera: str
    kind: str  # "movie" or "sequence"
    path: Path
    take_frame: int  # the take's frame number of the source's first frame
    count: int  # frames from the first to the last (a sequence may have gaps in between)
    file_first: int = 0  # a sequence: the number in its first file's name
    # footage placed by registration (another size than the calibration): the part of the
    # calibrated image it covers, (left, top, width, height) in fractions of that image
    region: tuple[float, float, float, float] | None = None


@dataclass
class TakeFootage:
    first_frame: int  # the take's first frame number (its first AMC frame)
    footage: dict[str, TakeSource] = field(default_factory=dict)
    masks: dict[str, TakeSource] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _sequence(camera: str, folder: Path, shift: int) -> TakeSource | None:
    numbered = {}
    for path in folder.iterdir() if folder.is_dir() else ():
        if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
            number = frame_number_of(path)
            if number is not None:
                numbered.setdefault(number, path)
    if not numbered:
        return None
    first, last = min(numbered), max(numbered)
    return TakeSource(camera, "sequence", numbered[first], first - shift, last - first + 1, first)


def take_footage(take_dir) -> TakeFootage:
    """The footage and masks of the take in ``take_dir`` (see the module docstring).

    A camera whose footage is gone or unreadable is left out and said in ``notes``; a take
    folder without ``quality.json`` (not made by ``capture``) is an error."""
    take_dir = Path(take_dir)
    report_path = take_dir / "quality.json"
    try:
        report = json.loads(report_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PipelineError(f"{take_dir}: no quality.json; choose a take folder that Capture wrote") from None
    except (OSError, ValueError) as exc:
        raise FileFormatError(report_path, f"cannot be read as JSON ({exc})") from None
    frames = report.get("frames") or []
    record = report.get("footage") or {}
    if not frames or not isinstance(record.get("cameras"), dict):
        raise FileFormatError(report_path, "records no frames or no footage; not a take that capture wrote")
    numbers = sorted(int(f["frame"]) for f in frames)
    result = TakeFootage(first_frame=numbers[0])
    if numbers[-1] - numbers[0] + 1 != len(numbers):
        # the take's action has one key per captured frame, the footage one image per number
        result.notes.append(
            f"the take's frame numbers have gaps ({len(numbers)} frames from {numbers[0]} to {numbers[-1]}): "
            "the footage lines up with its first frame only"
        )
    kind = record.get("kind")
    for camera, entry in record["cameras"].items():
        shift = int(entry.get("offset_frames") or 0)
        file = Path(str(entry.get("file") or ""))
        if kind == "videos":
            if not file.is_file():
                result.notes.append(f"camera {camera!r}: the video {file} is gone")
                continue
            first = entry.get("first_frame")
            count = entry.get("frames")
            result.footage[camera] = TakeSource(
                camera,
                "movie",
                file,
                # takes from before first_frame was recorded: the video starts at 0 (--first-frame)
                int(first) if first is not None else -shift,
                int(count) if count else 0,
            )
        else:
            folder = file if file.is_dir() else file.parent
            source = _sequence(camera, folder, shift)
            if source is None:
                result.notes.append(f"camera {camera!r}: no numbered images in {folder}")
                continue
            result.footage[camera] = source
        if entry.get("decision") == "placed":
            result.footage[camera] = replace(result.footage[camera], region=_placed_region(entry))
    masks = take_dir / "masks"
    for folder in sorted(masks.iterdir()) if masks.is_dir() else ():
        source = _sequence(folder.name, folder, 0)
        if source is not None:
            result.masks[folder.name] = source
    return result


def _placed_region(entry) -> tuple[float, float, float, float]:
    # footage pixel u lands at calibrated u_cal with u_cal + 0.5 = scale·(u + 0.5) + offset,
    # so its edges span [offset, offset + scale·size] in calibrated edge coordinates
    (w, h), (cw, ch) = entry["size"], entry["calibrated_size"]
    scale, (ox, oy) = float(entry["scale"]), entry["offset"]
    return (ox / cw, oy / ch, scale * w / cw, scale * h / ch)


def blender_background_placement(region, K, size) -> tuple[float, float, float]:
    """Blender background image settings (scale, offset x, offset y; frame method Fit)
    that show footage covering ``region`` (see :class:`TakeSource`) of the calibrated image
    of a camera with intrinsics ``K`` at ``size``, as Blender sets that camera up
    (``cameras.blender_camera_parameters``).

    Blender 4.2–5.0 draws a Fit background as a quad of the camera frame's width × scale
    (image wider than the frame) or height × scale, centred on the frame plus the offset,
    whose x is multiplied by min(1, a) and y divided by max(1, a)·(image aspect / a), a
    being the frame's aspect (overlay_image.cc, camera_background_images_matrix_get); the
    frame's larger side under its sensor fit is 1. Exact for square pixels; with fx ≠ fy a
    Fit quad keeps the image's own aspect, off by the pixel aspect (under 0.5 % for real
    calibrations)."""
    x0, y0, fw, fh = (float(v) for v in region)
    params = blender_camera_parameters(K, size)
    width, height = params.resolution_x, params.resolution_y
    frame_aspect = width * params.pixel_aspect_x / (height * params.pixel_aspect_y)
    frame_w = 1.0 if params.sensor_fit == "HORIZONTAL" else frame_aspect
    frame_h = frame_w / frame_aspect
    image_aspect = (fw * width) / (fh * height)
    scale = fw if image_aspect > frame_aspect else fh
    dx = (x0 + fw / 2 - 0.5) * frame_w
    dy = -(y0 + fh / 2 - 0.5) * frame_h  # image rows go down, Blender's y up
    return scale, dx / min(1.0, frame_aspect), dy * max(1.0, frame_aspect) * image_aspect / frame_aspect
