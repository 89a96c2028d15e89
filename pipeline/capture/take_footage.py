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
from dataclasses import dataclass, field
from pathlib import Path

from ..core import FileFormatError, PipelineError
from .footage import IMAGE_SUFFIXES, frame_number_of


@dataclass(frozen=True)
class TakeSource:
    """One camera's frames to show: a video or the first file of an image sequence."""

    camera: str
    kind: str  # "movie" or "sequence"
    path: Path
    take_frame: int  # the take's frame number of the source's first frame
    count: int  # frames from the first to the last (a sequence may have gaps in between)
    file_first: int = 0  # a sequence: the number in its first file's name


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
            result.notes.append(
                f"camera {camera!r}: its footage was placed in the calibrated image by registration "
                "(another size); it is shown fitted to the camera frame, not shifted"
            )
    masks = take_dir / "masks"
    for folder in sorted(masks.iterdir()) if masks.is_dir() else ():
        source = _sequence(folder.name, folder, 0)
        if source is not None:
            result.masks[folder.name] = source
    return result
