"""Training datasets: silhouettes of posed actors in calibrated cameras, with their poses.

Layout of a DATASET directory (all written atomically, so a kill leaves whole files):

- ``manifest.json``: format name and version, cameras, sizes, chunking, render settings,
  and ``complete`` once every chunk is written.
- ``cameras.json``: the cameras at the rendered resolution (our calibration JSON).
- ``actor.asf`` and ``poses.amc``: the actor's skeleton and the true pose of every frame,
  numbered with the dataset's frame ids.
- ``placements.npz``: per frame the world offset added after the fixed ASF → world
  mapping and the resulting world root position.
- ``sources.json``: where each pose came from.
- ``chunks/chunk_NNNNN.npz``: for a run of frames, per camera the masks packed one bit per
  pixel (``mask_<i>``), optional colour frames (``rgb_<i>``) and per-view flags.

Read it with :func:`open_dataset`.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import load_calibration
from ..core import FileFormatError, PipelineError, atomic_write, read_versioned_json, write_text_atomic
from ..motion import read_amc, read_asf

FORMAT_NAME = "silhouette-mocap-dataset"
FORMAT_VERSION = 1
FLAG_OUT_OF_VIEW = 1  # a joint projects outside the image
FLAG_TOUCHES_BORDER = 2  # the silhouette reaches the image border
FLAG_EMPTY = 4  # nothing of the actor is visible


CHUNK_COMPRESSION = 1  # zlib level: packed masks shrink nearly as much as at 6, 3x faster


def chunk_path(root: Path, index: int) -> Path:
    return Path(root) / "chunks" / f"chunk_{index:05d}.npz"


def write_chunk(
    root: Path, index: int, masks: list[np.ndarray], flags: np.ndarray, rgb: list[np.ndarray] | None = None
) -> None:
    """Store one chunk: ``masks[c]`` is (n, H, W) uint8 (non-zero = actor), ``rgb[c]``
    (n, H, W, 3) uint8."""
    arrays = {"flags": np.asarray(flags, dtype=np.uint8)}
    for c, m in enumerate(masks):
        m = np.asarray(m) > 0
        arrays[f"mask_{c}"] = np.packbits(m, axis=-1)
        arrays[f"shape_{c}"] = np.array(m.shape, dtype=np.int64)
    for c, image in enumerate(rgb or []):
        arrays[f"rgb_{c}"] = np.asarray(image, dtype=np.uint8)
    with atomic_write(chunk_path(root, index), "wb") as handle:
        savez(handle, arrays, CHUNK_COMPRESSION)


def savez(handle, arrays: dict, level: int) -> None:
    """``np.savez_compressed`` with a chosen zlib level (it always uses the default, 6);
    the result is an ordinary .npz that ``np.load`` reads."""
    with zipfile.ZipFile(handle, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=level) as archive:
        for name, array in arrays.items():
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(array), allow_pickle=False)


def chunk_is_valid(root: Path, index: int, n_cameras: int, n_frames: int, with_rgb: bool, image_sizes=None) -> bool:
    """True when the chunk exists, reads back whole (zip CRCs) and holds every array it
    should, with the right shapes."""
    path = chunk_path(root, index)
    if not path.is_file():
        return False
    try:
        with np.load(path, allow_pickle=False) as data:
            if data["flags"].shape != (n_frames, n_cameras):
                return False
            for c in range(n_cameras):
                shape = tuple(int(v) for v in data[f"shape_{c}"])
                packed = data[f"mask_{c}"]
                if len(shape) != 3 or shape[0] != n_frames or packed.shape != (n_frames, shape[1], (shape[2] + 7) // 8):
                    return False
                if image_sizes is not None and (shape[2], shape[1]) != tuple(image_sizes[c]):
                    return False
                if with_rgb and data[f"rgb_{c}"].shape != shape + (3,):
                    return False
    except Exception:  # noqa: BLE001 - any unreadable chunk is simply rendered again
        return False
    return True


def remove_stale_temporaries(root: Path) -> None:
    """Delete half-written chunk files that a killed run left behind."""
    for tmp in (Path(root) / "chunks").glob(".chunk_*.tmp"):
        tmp.unlink(missing_ok=True)


@dataclass
class Dataset:
    path: Path
    manifest: dict

    @property
    def camera_names(self) -> list[str]:
        return list(self.manifest["cameras"])

    @property
    def image_sizes(self) -> list[tuple[int, int]]:
        """(width, height) of every camera's masks."""
        return [tuple(s) for s in self.manifest["image_sizes"]]

    @property
    def n_frames(self) -> int:
        return int(self.manifest["n_frames"])

    @property
    def frame_ids(self) -> np.ndarray:
        return self.poses.frame_ids

    @property
    def skeleton(self):
        if not hasattr(self, "_skeleton"):
            self._skeleton = read_asf(self.path / "actor.asf")
        return self._skeleton

    @property
    def poses(self):
        """The true pose of every frame (a Motion of :attr:`skeleton`)."""
        if not hasattr(self, "_poses"):
            self._poses = read_amc(self.path / "poses.amc", self.skeleton)
            if self._poses.n_frames != self.n_frames:
                raise FileFormatError(
                    self.path / "poses.amc", f"{self._poses.n_frames} frames, the manifest says {self.n_frames}"
                )
        return self._poses

    @property
    def placements(self) -> np.ndarray:
        """(F, 3) world offset of every frame (added after the ASF → world mapping)."""
        return self._placement_array("offsets")

    @property
    def world_roots(self) -> np.ndarray:
        """(F, 3) world position of the root in every frame."""
        return self._placement_array("world_root")

    def _placement_array(self, key):
        path = self.path / "placements.npz"
        try:
            with np.load(path, allow_pickle=False) as data:
                return data[key].copy()
        except (OSError, KeyError, ValueError) as exc:
            raise FileFormatError(path, f"unreadable placements ({exc})") from None

    @property
    def sources(self) -> list[str]:
        return json.loads((self.path / "sources.json").read_text())

    def cameras(self):
        return load_calibration(self.path / "cameras.json")

    def _camera_index(self, camera) -> int:
        if isinstance(camera, (int, np.integer)):
            if not 0 <= camera < len(self.camera_names):
                raise PipelineError(f"{self.path}: camera index {camera} out of range")
            return int(camera)
        try:
            return self.camera_names.index(camera)
        except ValueError:
            raise PipelineError(
                f"{self.path}: no camera {camera!r} (cameras: {', '.join(self.camera_names)})"
            ) from None

    def _chunks(self):
        size = int(self.manifest["chunk_size"])
        for index in range(int(self.manifest["n_chunks"])):
            n = min(size, self.n_frames - index * size)
            yield index, n

    def _load(self, index, key):
        path = chunk_path(self.path, index)
        try:
            with np.load(path, allow_pickle=False) as data:
                if key.startswith("mask_"):
                    c = key.split("_")[1]
                    shape = tuple(int(v) for v in data[f"shape_{c}"])
                    return np.unpackbits(data[key], axis=-1, count=shape[-1]).astype(np.uint8) * 255
                return data[key]
        except FileNotFoundError:
            raise FileFormatError(
                path, "missing chunk; the dataset is incomplete (run the render command again to finish it)"
            ) from None
        except KeyError:
            raise FileFormatError(path, f"has no {key!r}") from None
        except (OSError, ValueError) as exc:
            raise FileFormatError(path, f"corrupt chunk ({exc})") from None

    def masks(self, camera) -> np.ndarray:
        """(frames, H, W) uint8 silhouettes of one camera, 255 where the actor is."""
        c = self._camera_index(camera)
        return np.concatenate([self._load(i, f"mask_{c}") for i, _ in self._chunks()], axis=0)

    def rgb(self, camera) -> np.ndarray:
        """(frames, H, W, 3) uint8 colour frames of one camera, if rendered with --rgb."""
        if not self.manifest.get("rgb"):
            raise PipelineError(f"{self.path}: rendered without --rgb; no colour frames")
        c = self._camera_index(camera)
        return np.concatenate([self._load(i, f"rgb_{c}") for i, _ in self._chunks()], axis=0)

    def flags(self) -> np.ndarray:
        """(frames, cameras) bit flags (FLAG_OUT_OF_VIEW, FLAG_TOUCHES_BORDER, FLAG_EMPTY)."""
        return np.concatenate([self._load(i, "flags") for i, _ in self._chunks()], axis=0)

    def mask_rows(self, cameras=None, cached_chunks: int = 2) -> MaskRows:
        """Frame f's silhouettes, ``rows[f][c]`` for camera c of ``cameras`` (names or
        indices; default all), read chunk by chunk as they are asked for, so a long take
        is never in memory whole."""
        order = [self._camera_index(c) for c in (cameras if cameras is not None else self.camera_names)]
        return MaskRows(self, order, cached_chunks)

    def iter_chunks(self):
        """(row slice, [masks per camera]) per chunk, for streaming large datasets."""
        size = int(self.manifest["chunk_size"])
        for index, n in self._chunks():
            yield slice(index * size, index * size + n), self._chunk_masks(index, range(len(self.camera_names)))

    def _chunk_masks(self, index: int, cameras) -> list[np.ndarray]:
        """Chunk ``index``'s silhouettes of the cameras (indices) in ``cameras``."""
        return [self._load(index, f"mask_{c}") for c in cameras]


class MaskRows:
    """A dataset's silhouettes by frame (see :meth:`Dataset.mask_rows`). The last
    ``cached_chunks`` chunks read stay unpacked: passes over the frames forwards and
    backwards read each chunk about once per pass."""

    def __init__(self, dataset: Dataset, cameras, cached_chunks: int = 2):
        self.dataset = dataset
        self.cameras = list(cameras)
        self.cached_chunks = max(1, int(cached_chunks))
        self._size = int(dataset.manifest["chunk_size"])
        self._cache: dict[int, list[np.ndarray]] = {}
        self.chunk_reads = 0

    def __len__(self) -> int:
        return self.dataset.n_frames

    def __getitem__(self, frame: int) -> list[np.ndarray]:
        frame = int(frame)
        if not 0 <= frame < len(self):
            raise IndexError(f"{self.dataset.path}: frame row {frame} out of range (0–{len(self) - 1})")
        index = frame // self._size
        if index not in self._cache:
            if len(self._cache) >= self.cached_chunks:
                self._cache.pop(next(iter(self._cache)))
            self._cache[index] = self.dataset._chunk_masks(index, self.cameras)
            self.chunk_reads += 1
        return [m[frame - index * self._size] for m in self._cache[index]]

    @property
    def resident_chunks(self) -> int:
        return len(self._cache)


def write_manifest(root: Path, manifest: dict) -> None:
    write_text_atomic(Path(root) / "manifest.json", json.dumps(manifest, indent=2) + "\n")


def open_dataset(path) -> Dataset:
    """Open a dataset written by ``pipeline render``; a bad or unfinished one is an error."""
    path = Path(path)
    manifest_path = path / "manifest.json"
    if not path.is_dir():
        raise PipelineError(f"{path}: not a dataset directory")
    manifest = read_versioned_json(manifest_path, FORMAT_NAME, FORMAT_VERSION, "'pipeline render'")
    if not manifest.get("complete"):
        raise FileFormatError(
            manifest_path,
            "the dataset is incomplete (rendering was interrupted); run the same render command again to finish it",
        )
    for key in ("cameras", "image_sizes", "n_frames", "chunk_size", "n_chunks"):
        if key not in manifest:
            raise FileFormatError(manifest_path, f"missing key {key!r}")
    return Dataset(path, manifest)
