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

Sizes are decided per camera from evidence when the footage is opened (rules in
:mod:`pipeline.capture.footage_size`): the calibrated size is used as it is; an exact
uniform scale of it (a 544x960 proxy of 1088x1920) is resized (``scaled``); any other size
is placed by registering the footage against a *reference* of the same camera at the
calibrated size in the same static room (``references``, the ``--reference CAM=FILE``
option: a video or an image, e.g. another take) — a crop or pad goes in without
resampling, zeros where the footage has no pixels, and :meth:`Footage.valid_region` says
which part of each working image is real. Without a reference, without one clear
registration peak, or for another aspect ratio, the footage is refused with an error
naming the camera, the file and both sizes. ``scale`` sets a working resolution for the
whole take (e.g. 0.25 to segment at a quarter of the calibrated size);
:attr:`Footage.cameras` are the calibrated cameras at that resolution, so projections stay
exact. Background plates follow the same rules (:func:`read_background_plates`).

Frame rate: an explicit ``fps`` wins; otherwise the videos' own rate. Videos whose rates
disagree beyond rounding (59.94 and 60 agree, 30 and 60 do not) are refused, ``fps`` or
not, because frames are paired by number. Image folders carry no rate: without ``fps``
they get :data:`DEFAULT_FPS` (120, what the command line always used), said in the notes.

``offsets`` (``--offset CAM=K``): camera CAM's frame n + K is simultaneous with the other
cameras' frame n (its frame numbers are lowered by K; K may be negative). Videos that
differ in length after the offsets are refused unless ``trim`` (``--trim``) keeps only the
frames every camera has; folders with gaps are reported frame by frame as before, and
``trim`` limits them to the common range too. :meth:`Footage.describe` records all of it
(per camera: size, calibrated size, decision, scale, offset, valid region, reference,
registration score and runner-up; the rate and its source; offsets; frame range).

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
from .footage_size import REGISTRATION_FRAMES, SizeDecision, decide, grey_median, reference_grey

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
KINDS = ("videos", "images", "masks")

# Two videos run at "the same rate" when their rates differ by no more than this
# (relative): 59.94 and 60 fps agree, 30 and 60 do not.
FPS_TOLERANCE = 0.005
# The rate of footage that carries none (image folders) when --fps is not given.
DEFAULT_FPS = 120.0
# Frames a registration samples from: the first this many of a video (10 s at 60 fps).
SAMPLE_SPAN = 600

_DIGITS = re.compile(r"(\d+)")


# --- the per-frame quality record ------------------------------------------------------------


@dataclass
class QualityRecord:
    """Problems found per frame and camera by every capture stage.

    ``flags[frame][camera]`` is a list of ``(flag, detail)``. Flags used by the pipeline:
    ``missing``, ``unreadable`` (footage; size decisions are take-wide, in
    :meth:`Footage.describe`); ``empty``, ``too_large``,
    ``touches_border``, ``segmentation_failed`` (segmentation; the last from the multi-view
    check); ``outlier_view`` (root tracking). ``notes`` holds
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
    """Sorted (frame, path) list of one camera's folder; ``shift`` frames are subtracted
    from the numbers in the file names (the camera's start offset)."""

    def __init__(self, camera: str, folder: Path, shift: int = 0):
        self.camera = camera
        self.folder = folder
        self.path = folder
        self.fps = None
        by_frame: dict[int, Path] = {}
        self.ignored: list[str] = []
        for path in sorted(folder.iterdir()):
            if not path.is_file() or path.suffix.lower() not in IMAGE_SUFFIXES:
                continue
            number = frame_number_of(path)
            if number is None:
                self.ignored.append(path.name)
                continue
            number -= int(shift)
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

    def open(self, as_mask: bool, quality=None):
        for number in self.frames:
            path = self._paths[number]
            yield number, path, _read_image_file(path, as_mask)

    def first(self, as_mask: bool):
        """(path, image) of the first readable frame, or (first path, None)."""
        for number in self.frames:
            image = _read_image_file(self._paths[number], as_mask)
            if image is not None:
                return self._paths[number], image
        return self._paths[self.frames[0]], None

    def sample(self, count: int) -> list:
        picks = np.unique(np.linspace(0, len(self.frames) - 1, min(count, len(self.frames))).round().astype(int))
        images = [_read_image_file(self._paths[self.frames[i]], False) for i in picks]
        return [im for im in images if im is not None]


def _video_frames(path: Path, count: int) -> list:
    """Up to ``count`` frames spread evenly over the first :data:`SAMPLE_SPAN` frames of a
    video (read in order: seeking decodes from the last key frame each time, which in a
    video with few key frames costs more than reading through)."""
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return []
        total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        span = max(1, min(total, SAMPLE_SPAN))
        picks = set(np.linspace(0, span - 1, max(1, min(count, span))).round().astype(int).tolist())
        out = []
        for index in range(span):
            if not capture.grab():
                break
            if index in picks:
                ok, image = capture.retrieve()
                if ok:
                    out.append(image)
        return out
    finally:
        capture.release()


def _reference_frames(path: Path) -> list:
    """The frames of a reference: one image, or several spread over a video."""
    if not path.is_file():
        raise FileFormatError(path, "reference file does not exist")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        image = _read_image_file(path, as_mask=False)
        return [] if image is None else [image]
    return _video_frames(path, REGISTRATION_FRAMES)


class _VideoStream:
    def __init__(self, camera: str, path: Path, first_frame: int, shift: int = 0):
        self.camera = camera
        self.path = path
        self.first_frame = int(first_frame) - int(shift)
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
                    image = _binary(image)
                yield self.first_frame + index, self.path, image
                index += 1
            if self.declared_frames is not None and index < self.declared_frames:
                quality.note(
                    f"camera {self.camera!r}: {self.path} decoded {index} frames, "
                    f"its header says {self.declared_frames}"
                )
        finally:
            capture.release()

    def first(self, as_mask: bool):
        frames = _video_frames(self.path, 1)
        if not frames:
            raise FileFormatError(self.path, f"camera {self.camera!r}: no frame of this video can be decoded")
        return self.path, _binary(frames[0]) if as_mask else frames[0]

    def sample(self, count: int) -> list:
        return _video_frames(self.path, count)


def _binary(image):
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return np.where(image > 127, 255, 0).astype(np.uint8)


# --- the take --------------------------------------------------------------------------------


def _rates_agree(a: float, b: float) -> bool:
    return abs(a / b - 1.0) <= FPS_TOLERANCE


class Footage:
    """All cameras of one take; iterate to get ``(frame_number, {camera: image or None})``.

    Build with :func:`open_videos` or :func:`open_image_folders`. ``quality`` collects the
    problems of the last pass (it is cleared when a new pass starts). Every camera's size
    decision is made when the footage is opened (see :mod:`.footage_size`), so a mismatch
    fails before any work is done; :meth:`describe` records the decisions, the frame rate
    and its source, the offsets and the frame range for the take's ``quality.json``.
    """

    def __init__(
        self,
        cameras,
        streams: dict,
        kind: str,
        scale: float = 1.0,
        fps: float | None = None,
        offsets: dict | None = None,
        references: dict | None = None,
        trim: bool = False,
    ):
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
        self.offsets = {n: int(k) for n, k in (offsets or {}).items()}
        self.references = {n: Path(p) for n, p in (references or {}).items()}
        self.trim = bool(trim)
        self.notes: list[str] = []
        self.quality = QualityRecord()
        self.fps, self.fps_source = self._resolve_fps(fps)
        self.span = self._resolve_span()
        self._decisions: dict[str, dict] = {}
        self._primary: dict[str, SizeDecision] = {}
        for cam in self.calibrated:
            path, image = streams[cam.name].first(self.is_mask)
            if image is None:
                continue  # no readable frame: every frame is reported unreadable
            self._primary[cam.name] = self._decide(cam, path, image, first=True)

    # -- frame rate, frame range -------------------------------------------------------------

    def _resolve_fps(self, given):
        rates = {n: s.fps for n, s in self._streams.items() if s.fps}
        if rates:
            slow = min(rates, key=rates.get)
            fast = max(rates, key=rates.get)
            if not _rates_agree(rates[slow], rates[fast]):
                listed = ", ".join(f"{n} {r:g} fps" for n, r in rates.items())
                raise PipelineError(
                    f"the videos disagree on the frame rate ({listed}): camera {slow!r} runs at "
                    f"{rates[slow]:g} fps and camera {fast!r} at {rates[fast]:g}; frames are paired by "
                    "number, so re-encode them at one rate (--fps cannot fix this)"
                )
        if given is not None:
            if not given > 0:
                raise PipelineError(f"--fps must be positive, got {given}")
            return float(given), "given"
        if rates:
            return float(rates[self.names[0]] if self.names[0] in rates else next(iter(rates.values()))), "videos"
        self.notes.append(f"the footage has no frame rate; {DEFAULT_FPS:g} fps assumed (give --fps)")
        return DEFAULT_FPS, "default"

    def _resolve_span(self):
        """The (first, last) frame number captured when trimming, else None; checks that
        videos agree in length."""
        ranges = {}
        for name in self.names:
            frames = self._streams[name].frames
            if frames is None:
                self.notes.append(f"camera {name!r}: the video does not say how many frames it has")
                return None
            ranges[name] = (frames[0], frames[-1], len(frames))
        first = max(r[0] for r in ranges.values())
        last = min(r[1] for r in ranges.values())
        differ = len({r[:2] for r in ranges.values()}) > 1
        if differ and first > last:
            listed = ", ".join(f"{n} {a}–{b}" for n, (a, b, _) in ranges.items())
            raise PipelineError(f"the cameras share no frame (frame numbers after the offsets: {listed})")
        is_video = any(isinstance(s, _VideoStream) for s in self._streams.values())
        if differ and is_video and not self.trim:
            listed = ", ".join(f"{n} has {c} frames ({a}–{b})" for n, (a, b, c) in ranges.items())
            raise PipelineError(
                f"the videos differ in length after the offsets: {listed}; give --trim to capture only the "
                f"{last - first + 1} common frames {first}–{last}, or --offset CAM=K to line them up"
            )
        if self.trim and differ:
            return (first, last)
        return None

    # -- sizes -------------------------------------------------------------------------------

    def _decide(self, cam: Camera, path, image, first: bool) -> SizeDecision:
        size = (image.shape[1], image.shape[0])
        known = self._decisions.setdefault(cam.name, {})
        if size in known:
            return known[size]
        stream = self._streams[cam.name]
        ref_path = self.references.get(cam.name)
        if first:
            reference = None
            if ref_path is not None:

                def reference():
                    return reference_grey(cam.name, ref_path, cam.size, _reference_frames)

            decision = decide(
                cam.name,
                stream.path,
                size,
                cam.size,
                sample=lambda: grey_median(stream.sample(REGISTRATION_FRAMES)),
                reference=reference,
                reference_path=ref_path,
                is_mask=self.is_mask,
            )
        else:
            # a size change inside one camera's footage: only exact or uniform scales
            decision = decide(cam.name, path, size, cam.size, is_mask=self.is_mask)
        known[size] = decision
        return decision

    def valid_region(self, name: str) -> tuple[int, int, int, int]:
        """The part of camera ``name``'s working image that holds real pixels, as
        (x0, y0, x1, y1), x1 and y1 exclusive; outside it (zeros) is unknown, not background."""
        cam = self.cameras[self.names.index(name)]
        decision = self._primary.get(name)
        if decision is None:
            return (0, 0, cam.width, cam.height)
        return decision.valid_at(cam.size)

    def describe(self) -> dict:
        """What was decided about this footage, JSON-ready (the take's quality.json)."""
        cameras = {}
        for cam in self.cameras:
            decision = self._primary.get(cam.name)
            entry = (
                decision.to_dict(cam.size)
                if decision is not None
                else {"file": str(self._streams[cam.name].path), "decision": "unreadable"}
            )
            entry["offset_frames"] = self.offsets.get(cam.name, 0)
            stream = self._streams[cam.name]
            frames = stream.frames
            entry["frames"] = None if frames is None else len(frames)
            # the take's number of the camera's first frame: where a viewer lines it up
            entry["first_frame"] = frames[0] if frames else getattr(stream, "first_frame", None)
            if cam.name in self.references and entry.get("reference") is None:
                entry["reference_unused"] = str(self.references[cam.name])
            cameras[cam.name] = entry
        numbers = self.frame_numbers()
        return {
            "kind": self.kind,
            "fps": self.fps,
            "fps_source": self.fps_source,
            "video_fps": {n: s.fps for n, s in self._streams.items() if s.fps},
            "offsets": {n: self.offsets.get(n, 0) for n in self.names},
            "trim": self.trim,
            "frame_range": None if not numbers else [numbers[0], numbers[-1]],
            "scale": self.scale,
            "cameras": cameras,
            "notes": list(self.notes),
        }

    # -- frames ------------------------------------------------------------------------------

    @property
    def is_mask(self) -> bool:
        return self.kind == "masks"

    def frame_numbers(self) -> list[int] | None:
        """Every frame number of the take (the union over cameras, within the trimmed
        range), or None if unknown (a video without a frame count in its header)."""
        numbers = set()
        for stream in self._streams.values():
            frames = stream.frames
            if frames is None:
                return None
            numbers.update(frames)
        if self.span is not None:
            numbers = {n for n in numbers if self.span[0] <= n <= self.span[1]}
        return sorted(numbers)

    def __iter__(self) -> Iterator[tuple[int, dict]]:
        return self.frames()

    def _reader(self, name: str):
        reader = self._streams[name].open(self.is_mask, self.quality)
        if self.span is None:
            yield from reader
            return
        try:
            for item in reader:
                if item[0] > self.span[1]:
                    return
                if item[0] >= self.span[0]:
                    yield item
        finally:
            reader.close()

    def frames(self, limit: int | None = None) -> Iterator[tuple[int, dict]]:
        """Synchronised frames in increasing frame number; at most ``limit`` of them."""
        self.quality = QualityRecord()
        for message in self.notes:
            self.quality.note(message)
        readers = {name: self._reader(name) for name in self.names}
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
        full = next(c for c in self.calibrated if c.name == cam.name)
        decision = self._decide(full, path, image, first=cam.name not in self._primary)
        self._primary.setdefault(cam.name, decision)
        image = decision.apply(image)
        if (image.shape[1], image.shape[0]) != cam.size:
            shrink = cam.width < image.shape[1]
            interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            image = cv2.resize(image, cam.size, interpolation=interp)
        if self.is_mask and (decision.resamples or decision.decision == "scaled" or cam.size != full.size):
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


def open_videos(
    cameras,
    videos: dict,
    kind: str = "videos",
    scale: float = 1.0,
    first_frame: int = 0,
    fps: float | None = None,
    offsets: dict | None = None,
    references: dict | None = None,
    trim: bool = False,
) -> Footage:
    """Footage from one video per camera; ``videos`` maps camera name → file. ``offsets``
    maps a camera to K: its frame n + K is simultaneous with the others' frame n."""
    cameras = list(cameras)
    names = _check_names(cameras, videos, "a video is given")
    _check_names(cameras, offsets or {}, "--offset is given")
    _check_names(cameras, references or {}, "--reference is given")
    missing = [n for n in names if n not in videos]
    if missing:
        raise PipelineError(
            f"no video for camera {missing[0]!r} "
            f"({len(missing)} of {len(names)} cameras have none); pass "
            f"--videos {missing[0]}=FILE for each calibrated camera"
        )
    offsets = offsets or {}
    streams = {n: _VideoStream(n, Path(videos[n]), first_frame, offsets.get(n, 0)) for n in names}
    return Footage(
        cameras,
        streams,
        "masks" if kind == "masks" else "videos",
        scale,
        fps=fps,
        offsets=offsets,
        references=references,
        trim=trim,
    )


def open_image_folders(
    cameras,
    root,
    kind: str = "images",
    scale: float = 1.0,
    fps: float | None = None,
    offsets: dict | None = None,
    references: dict | None = None,
    trim: bool = False,
) -> Footage:
    """Footage from ``root/<camera>/<frame>.png|jpg`` (``kind`` "images" or "masks")."""
    if kind not in ("images", "masks"):
        raise PipelineError(f"image folders hold 'images' or 'masks', not {kind!r}")
    root = Path(root)
    if not root.is_dir():
        raise PipelineError(f"footage folder {root} does not exist")
    cameras = list(cameras)
    _check_names(cameras, offsets or {}, "--offset is given")
    _check_names(cameras, references or {}, "--reference is given")
    offsets = offsets or {}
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
        streams[cam.name] = _FolderStream(cam.name, folder, offsets.get(cam.name, 0))
    return Footage(cameras, streams, kind, scale, fps=fps, offsets=offsets, references=references, trim=trim)


def parse_camera_files(items, option: str = "--videos") -> dict:
    """``["cam1=a.mp4", "cam2=b.mp4"]`` (the ``--videos`` arguments) → {camera: path}."""
    out = {}
    for item in items:
        name, sep, path = str(item).partition("=")
        if not sep or not name or not path:
            raise PipelineError(f"{option} expects CAMERA=FILE, got {item!r}")
        if name in out:
            raise PipelineError(f"{option} names camera {name!r} twice")
        out[name] = Path(path)
    return out


def parse_camera_offsets(items) -> dict:
    """``["cam2=3", "cam3=-1"]`` (the ``--offset`` arguments) → {camera: frames}."""
    out = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        try:
            frames = int(value)
        except ValueError:
            frames = None
        if not sep or not name or frames is None:
            raise PipelineError(f"--offset expects CAMERA=FRAMES (a whole number of frames), got {item!r}")
        if name in out:
            raise PipelineError(f"--offset names camera {name!r} twice")
        out[name] = frames
    return out


def read_background_plates(
    cameras, folder, scale: float = 1.0, references: dict | None = None, record: dict | None = None
) -> dict:
    """Clean plates ``folder/<camera>.png|jpg`` at each camera's (scaled) size.

    A plate's size is decided like the footage's (exact, an exact uniform scale, or placed
    by registration against ``references[camera]``); ``record`` (a dict) receives each
    camera's decision, valid region included, for the take's report."""
    folder = Path(folder)
    cameras = list(cameras)
    references = {n: Path(p) for n, p in (references or {}).items()}
    _check_names(cameras, references, "--reference is given")
    plates = {}
    for cam in cameras:
        candidates = [folder / f"{cam.name}{s}" for s in IMAGE_SUFFIXES]
        path = next((p for p in candidates if p.is_file()), None)
        if path is None:
            raise PipelineError(f"camera {cam.name!r}: no background plate {folder / cam.name}.png (or .jpg)")
        image = _read_image_file(path, as_mask=False)
        if image is None:
            raise FileFormatError(path, f"camera {cam.name!r}: background plate is not a readable image")
        ref_path = references.get(cam.name)

        def reference(cam=cam, ref_path=ref_path):
            return reference_grey(cam.name, ref_path, cam.size, _reference_frames)

        decision = decide(
            cam.name,
            path,
            (image.shape[1], image.shape[0]),
            cam.size,
            sample=lambda image=image: grey_median([image]),
            reference=reference if ref_path is not None else None,
            reference_path=ref_path,
        )
        image = decision.apply(image)
        target = cam.scaled(scale).size if scale != 1.0 else cam.size
        if (image.shape[1], image.shape[0]) != target:
            shrink = target[0] < image.shape[1]
            image = cv2.resize(image, target, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        plates[cam.name] = image
        if record is not None:
            record[cam.name] = decision.to_dict(target)
    return plates
