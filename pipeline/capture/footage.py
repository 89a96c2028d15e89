"""Footage of a take, one stream per calibrated camera, read frame by frame.

Three kinds of input, matched to the calibration by camera name:

- ``videos``: one video file per camera (anything OpenCV reads); the frame number is the
  video's frame index, counted from ``first_frame`` (0 by default).
- ``images``: a folder of colour images per camera, ``DIR/<camera>/<frame>.png|jpg``.
- ``masks``: ready-made silhouettes in the same layout, white = person; they come out as
  uint8 0/255 masks (anything brighter than mid-grey is the person).

For folders the frame number is the last run of digits in the file stem (``cam1_0042.png``
→ 42), so any zero padding or prefix works. Cameras are synchronised by frame number: a
frame is yielded for every number any camera has; a camera without that frame gives
``None`` and the gap goes into the :class:`QualityRecord`. Files that cannot be decoded
are reported and treated as missing.

Images whose size differs from the calibration are resized to it when the aspect ratio
agrees (a proxy or downscaled export; reported as ``rescaled``) and rejected with a
:class:`PipelineError` otherwise. ``scale`` sets a working resolution for the whole take
(e.g. 0.25 to segment at a quarter of the calibrated size); :attr:`Footage.cameras` are
the calibrated cameras at that resolution, so projections stay exact.

Memory is bounded: videos are decoded one frame at a time and folders are listed but read
one file per camera per frame. A :class:`Footage` can be iterated more than once (each pass
reopens the videos), which is how a background model learns from the first frames and
segmentation then starts again from the beginning.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..cameras import Camera
from ..core import FileFormatError, PipelineError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
KINDS = ("videos", "images", "masks")

# Two sizes have "the same aspect ratio" when they differ by less than this (relative):
# a 1920x1088 calibration against 960x540 footage is 0.7 % off (encoders pad to 16 rows).
ASPECT_TOLERANCE = 0.01

_DIGITS = re.compile(r"(\d+)")


# --- the per-frame quality record ------------------------------------------------------------


@dataclass
class QualityRecord:
    """Problems found per frame and camera by every capture stage.

    ``flags[frame][camera]`` is a list of ``(flag, detail)``. Flags used by the pipeline:
    ``missing``, ``unreadable``, ``rescaled`` (footage); ``empty``, ``too_large``,
    ``touches_border`` (segmentation); ``outlier_view`` (root tracking). ``notes`` holds
    take-wide remarks (a video shorter than its header says, …).
    """

    flags: dict = field(default_factory=lambda: defaultdict(lambda: defaultdict(list)))
    notes: list = field(default_factory=list)

    def add(self, frame: int, camera: str, flag: str, detail: str = "") -> None:
        self.flags[int(frame)][camera].append((flag, detail))

    def note(self, message: str) -> None:
        if message not in self.notes:
            self.notes.append(message)

    def camera_flags(self, frame: int, camera: str) -> list[str]:
        entry = self.flags.get(int(frame))
        if not entry or camera not in entry:
            return []
        return [flag for flag, _ in entry[camera]]

    def has(self, frame: int, camera: str, *flags: str) -> bool:
        found = self.camera_flags(frame, camera)
        return any(f in found for f in flags) if flags else bool(found)

    def frames_with(self, flag: str) -> list[int]:
        return sorted(
            f for f, cams in self.flags.items() if any(flag == name for entries in cams.values() for name, _ in entries)
        )

    def counts(self) -> dict:
        """How many (frame, camera) pairs carry each flag."""
        out: dict = defaultdict(int)
        for cams in self.flags.values():
            for entries in cams.values():
                for name in {name for name, _ in entries}:
                    out[name] += 1
        return dict(sorted(out.items()))

    def to_dict(self) -> dict:
        frames = {
            str(f): {
                cam: [{"flag": n, "detail": d} if d else {"flag": n} for n, d in entries]
                for cam, entries in sorted(cams.items())
            }
            for f, cams in sorted(self.flags.items())
        }
        return {"counts": self.counts(), "notes": list(self.notes), "frames": frames}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)


# --- per-camera streams -----------------------------------------------------------------------


def frame_number_of(path) -> int | None:
    """The frame number in a file name: the last run of digits in its stem."""
    runs = _DIGITS.findall(Path(path).stem)
    return int(runs[-1]) if runs else None


def _read_image_file(path: Path, as_mask: bool):
    """Decoded image (BGR uint8, or 0/255 mask) or None when the file is not an image."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    flags = cv2.IMREAD_GRAYSCALE if as_mask else cv2.IMREAD_COLOR
    image = cv2.imdecode(data, flags)
    if image is None:
        return None
    if image.dtype != np.uint8:  # 16-bit PNG/TIFF: keep the top byte's meaning
        image = (image.astype(np.float64) * (255.0 / np.iinfo(image.dtype).max)).round()
        image = image.astype(np.uint8)
    if as_mask:
        image = np.where(image > 127, 255, 0).astype(np.uint8)
    return image


class _FolderStream:
    """Sorted (frame, path) list of one camera's folder."""

    def __init__(self, camera: str, folder: Path):
        self.camera = camera
        self.folder = folder
        by_frame: dict[int, Path] = {}
        self.ignored: list[str] = []
        for path in sorted(folder.iterdir()):
            if not path.is_file() or path.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            number = frame_number_of(path)
            if number is None:
                self.ignored.append(path.name)
                continue
            if number in by_frame:
                raise FileFormatError(
                    path, f"camera {camera!r}: frame {number} appears twice (also {by_frame[number].name})"
                )
            by_frame[number] = path
        if not by_frame:
            raise PipelineError(f"camera {camera!r}: no numbered images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
        self.frames = sorted(by_frame)
        self._paths = by_frame

    def describe(self, frame: int) -> str:
        return str(self._paths[frame])

    def open(self, as_mask: bool):
        for number in self.frames:
            path = self._paths[number]
            yield number, path, _read_image_file(path, as_mask)


class _VideoStream:
    def __init__(self, camera: str, path: Path, first_frame: int):
        self.camera = camera
        self.path = path
        self.first_frame = int(first_frame)
        if not path.is_file():
            raise FileFormatError(path, f"camera {camera!r}: video file does not exist")
        capture = cv2.VideoCapture(str(path))
        try:
            if not capture.isOpened():
                raise FileFormatError(path, f"camera {camera!r}: OpenCV cannot open this video")
            count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
            self.declared_frames = int(count) if count and count > 0 else None
            self.fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0) or None
        finally:
            capture.release()

    @property
    def frames(self):
        if self.declared_frames is None:
            return None
        return list(range(self.first_frame, self.first_frame + self.declared_frames))

    def open(self, as_mask: bool, quality: QualityRecord):
        capture = cv2.VideoCapture(str(self.path))
        try:
            index = 0
            while True:
                ok, image = capture.read()
                if not ok:
                    break
                if as_mask:
                    if image.ndim == 3:
                        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
                    image = np.where(image > 127, 255, 0).astype(np.uint8)
                yield self.first_frame + index, self.path, image
                index += 1
            if self.declared_frames is not None and index < self.declared_frames:
                quality.note(
                    f"camera {self.camera!r}: {self.path} decoded {index} frames, "
                    f"its header says {self.declared_frames}"
                )
        finally:
            capture.release()


# --- the take --------------------------------------------------------------------------------


def _same_aspect(a, b) -> bool:
    return abs((a[0] / a[1]) / (b[0] / b[1]) - 1.0) <= ASPECT_TOLERANCE


class Footage:
    """All cameras of one take; iterate to get ``(frame_number, {camera: image or None})``.

    Build with :func:`open_videos` or :func:`open_image_folders`. ``quality`` collects the
    problems of the last pass (it is cleared when a new pass starts).
    """

    def __init__(self, cameras, streams: dict, kind: str, scale: float = 1.0):
        if kind not in KINDS:
            raise PipelineError(f"unknown footage kind {kind!r}; choose one of {KINDS}")
        if not scale > 0:
            raise PipelineError(f"footage scale must be positive, got {scale}")
        self.calibrated = list(cameras)
        self.kind = kind
        self.scale = float(scale)
        self.cameras: list[Camera] = [c.scaled(scale) if scale != 1.0 else c for c in self.calibrated]
        self.names = [c.name for c in self.cameras]
        self._streams = streams
        self.quality = QualityRecord()

    @property
    def is_mask(self) -> bool:
        return self.kind == "masks"

    @property
    def fps(self) -> float | None:
        rates = [s.fps for s in self._streams.values() if getattr(s, "fps", None)]
        return rates[0] if rates else None

    def frame_numbers(self) -> list[int] | None:
        """Every frame number of the take (the union over cameras), or None if unknown
        (a video without a frame count in its header)."""
        numbers = set()
        for stream in self._streams.values():
            frames = stream.frames
            if frames is None:
                return None
            numbers.update(frames)
        return sorted(numbers)

    def __iter__(self) -> Iterator[tuple[int, dict]]:
        return self.frames()

    def frames(self, limit: int | None = None) -> Iterator[tuple[int, dict]]:
        """Synchronised frames in increasing frame number; at most ``limit`` of them."""
        self.quality = QualityRecord()
        readers = {}
        for name in self.names:
            stream = self._streams[name]
            readers[name] = (
                stream.open(self.is_mask, self.quality)
                if isinstance(stream, _VideoStream)
                else stream.open(self.is_mask)
            )
        heads = {name: next(reader, None) for name, reader in readers.items()}
        ranges = {name: self._range(name) for name in self.names}
        yielded = 0
        try:
            while any(h is not None for h in heads.values()):
                if limit is not None and yielded >= limit:
                    return
                frame = min(h[0] for h in heads.values() if h is not None)
                images = {}
                for cam in self.cameras:
                    head = heads[cam.name]
                    if head is None or head[0] != frame:
                        self.quality.add(frame, cam.name, "missing", ranges[cam.name])
                        images[cam.name] = None
                        continue
                    _, path, image = head
                    heads[cam.name] = next(readers[cam.name], None)
                    images[cam.name] = self._conform(frame, cam, path, image)
                yield frame, images
                yielded += 1
        finally:
            for reader in readers.values():
                reader.close()

    def _range(self, name: str) -> str:
        frames = self._streams[name].frames
        if not frames:
            return "no such frame in this camera"
        return f"no such frame (camera has frames {frames[0]}–{frames[-1]})"

    def _conform(self, frame: int, cam: Camera, path, image):
        """The image at ``cam``'s size, or None (reported) when it cannot be used."""
        if image is None:
            self.quality.add(frame, cam.name, "unreadable", f"{path}: not a readable image")
            return None
        height, width = image.shape[:2]
        full = next(c for c in self.calibrated if c.name == cam.name)
        if (width, height) != full.size:
            if not _same_aspect((width, height), full.size):
                hint = (
                    " (rotated by 90°?)"
                    if (height, width) == full.size or _same_aspect((height, width), full.size)
                    else ""
                )
                raise FileFormatError(
                    path,
                    f"camera {cam.name!r}: image is {width}x{height} "
                    f"but the calibration says {full.width}x{full.height}, a "
                    f"different aspect ratio{hint}; re-export the footage or "
                    "recalibrate at this size",
                )
            self.quality.add(
                frame, cam.name, "rescaled", f"{width}x{height} resized to the calibrated {full.width}x{full.height}"
            )
        if (width, height) != cam.size:
            shrink = cam.width < width
            interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            image = cv2.resize(image, cam.size, interpolation=interp)
            if self.is_mask:
                image = np.where(image > 127, 255, 0).astype(np.uint8)
        return image


def _check_names(cameras, given, what):
    names = [c.name for c in cameras]
    unknown = [n for n in given if n not in names]
    if unknown:
        raise PipelineError(
            f"{what} for camera {unknown[0]!r}, which is not in the calibration (cameras: {', '.join(names)})"
        )
    return names


def open_videos(cameras, videos: dict, kind: str = "videos", scale: float = 1.0, first_frame: int = 0) -> Footage:
    """Footage from one video per camera; ``videos`` maps camera name → file."""
    cameras = list(cameras)
    names = _check_names(cameras, videos, "a video is given")
    missing = [n for n in names if n not in videos]
    if missing:
        raise PipelineError(
            f"no video for camera {missing[0]!r} "
            f"({len(missing)} of {len(names)} cameras have none); pass "
            f"--videos {missing[0]}=FILE for each calibrated camera"
        )
    streams = {n: _VideoStream(n, Path(videos[n]), first_frame) for n in names}
    return Footage(cameras, streams, "masks" if kind == "masks" else "videos", scale)


def open_image_folders(cameras, root, kind: str = "images", scale: float = 1.0) -> Footage:
    """Footage from ``root/<camera>/<frame>.png|jpg`` (``kind`` "images" or "masks")."""
    if kind not in ("images", "masks"):
        raise PipelineError(f"image folders hold 'images' or 'masks', not {kind!r}")
    root = Path(root)
    if not root.is_dir():
        raise PipelineError(f"footage folder {root} does not exist")
    cameras = list(cameras)
    streams = {}
    for cam in cameras:
        folder = root / cam.name
        if not folder.is_dir():
            present = sorted(p.name for p in root.iterdir() if p.is_dir())
            raise PipelineError(
                f"camera {cam.name!r}: no folder {folder} (expected one "
                f"sub-folder per calibrated camera; found: "
                f"{', '.join(present) or 'none'})"
            )
        streams[cam.name] = _FolderStream(cam.name, folder)
    return Footage(cameras, streams, kind, scale)


def parse_camera_files(items) -> dict:
    """``["cam1=a.mp4", "cam2=b.mp4"]`` (the ``--videos`` arguments) → {camera: path}."""
    out = {}
    for item in items:
        name, sep, path = str(item).partition("=")
        if not sep or not name or not path:
            raise PipelineError(f"--videos expects CAMERA=FILE, got {item!r}")
        if name in out:
            raise PipelineError(f"--videos names camera {name!r} twice")
        out[name] = Path(path)
    return out


def read_background_plates(cameras, folder, scale: float = 1.0) -> dict:
    """Clean plates ``folder/<camera>.png|jpg`` at each camera's (scaled) size."""
    folder = Path(folder)
    plates = {}
    for cam in cameras:
        candidates = [folder / f"{cam.name}{s}" for s in IMAGE_SUFFIXES]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            raise PipelineError(f"camera {cam.name!r}: no background plate {folder / cam.name}.png (or .jpg)")
        image = _read_image_file(path, as_mask=False)
        if image is None:
            raise FileFormatError(path, f"camera {cam.name!r}: background plate is not a readable image")
        size = (image.shape[1], image.shape[0])
        if not _same_aspect(size, cam.size):
            raise FileFormatError(
                path,
                f"camera {cam.name!r}: plate is {size[0]}x{size[1]}, "
                f"the calibration {cam.width}x{cam.height} (another aspect "
                "ratio)",
            )
        target = cam.scaled(scale).size if scale != 1.0 else cam.size
        if size != target:
            image = cv2.resize(image, target, interpolation=cv2.INTER_AREA if target[0] < size[0] else cv2.INTER_LINEAR)
        plates[cam.name] = image
    return plates
