"""Reading and writing the camera calibration files users already have.

Formats:

- Pose2Sim / Anipose ``Calib.toml``: one table per camera with ``name``, ``size`` (W, H),
  ``matrix`` (K), ``distortions``, ``rotation`` (Rodrigues vector) and ``translation``; the
  ``[metadata]`` table is skipped.
- EasyMocap ``intri.yml`` + ``extri.yml`` (OpenCV FileStorage): ``names`` and per camera
  ``K_<name>``, ``dist_<name>``, optional ``H_<name>``/``W_<name>``; ``R_<name>``
  (Rodrigues) or ``Rot_<name>`` (matrix) and ``T_<name>``.
- Our own JSON (``format`` / ``version`` header, matrices written out in full).
- Qualisys (QTM) calibration exports (``Calib.qca.txt``), read only and recognised by their
  ``<calibration>`` XML root whatever the file is called: see :func:`read_qualisys`.

All share the calibration world (Z-up metres, floor at z = 0, x_cam = R X + t) and keep
the camera order of the file. Every problem is a :class:`FileFormatError` naming the file
and the camera.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np

from ..core import FileFormatError, PipelineError, write_text_atomic
from .camera import DISTORTION_LENGTHS, Camera, is_rotation

JSON_FORMAT = "silhouette-mocap-calibration"
JSON_VERSION = 1

FORMATS = ("toml", "easymocap", "json")  # written and read
READ_ONLY_FORMATS = ("qualisys",)
# Qualisys cameras look down their own -z with +y up; OpenCV's look down +z with +y down
_QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


# --- entry points ---------------------------------------------------------------------------


def detect_format(path) -> str:
    """Which format ``path`` holds: "toml", "easymocap", "json" or "qualisys" (by content)."""
    path = Path(path)
    name = path.name.lower()
    if path.is_dir() or name in ("intri.yml", "intri.yaml", "extri.yml", "extri.yaml"):
        return "easymocap"
    if _is_qualisys(path):
        return "qualisys"
    suffix = path.suffix.lower()
    if suffix == ".toml":
        return "toml"
    if suffix == ".json":
        return "json"
    if suffix in (".yml", ".yaml"):
        return "easymocap"
    raise FileFormatError(
        path,
        "unknown calibration format: expected a .toml (Pose2Sim/"
        "Anipose), .json, a Qualisys export (.qca.txt) or an EasyMocap intri.yml or its directory",
    )


def load_calibration(path, image_size=None) -> list[Camera]:
    """Cameras of a calibration file, in file order; the format is detected from ``path``.

    ``image_size`` (W, H) is used only for EasyMocap files that do not store the size.
    """
    if not Path(path).exists():
        raise FileFormatError(path, "no such file or directory")
    kind = detect_format(path)
    if kind == "toml":
        return read_toml(path)
    if kind == "json":
        return read_json(path)
    if kind == "qualisys":
        return read_qualisys(path)
    return read_easymocap(path, image_size=image_size)


def save_calibration(path, cameras, kind: str | None = None) -> None:
    """Write ``cameras`` to ``path`` in ``kind`` (detected from the path when omitted)."""
    cameras = list(cameras)
    if not cameras:
        raise PipelineError("no cameras to write")
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise PipelineError(f"camera names must be unique, got {names}")
    if kind is None:
        path_ = Path(path)
        kind = "easymocap" if (path_.suffix == "" and not path_.is_file()) else detect_format(path)
    if kind == "toml":
        write_text_atomic(path, format_toml(cameras))
    elif kind == "json":
        write_json(path, cameras)
    elif kind == "easymocap":
        write_easymocap(path, cameras)
    elif kind in READ_ONLY_FORMATS:
        raise PipelineError(f"{path}: {kind} calibrations are read, not written; choose one of {FORMATS}")
    else:
        raise PipelineError(f"unknown calibration format {kind!r}; choose one of {FORMATS}")


# --- shared validation ----------------------------------------------------------------------


def _array(path, camera, key, value, shape):
    """``value`` as a float array of ``shape`` (None = any 1-D length), or a clear error."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise FileFormatError(path, f"camera {camera!r}: {key} must be numbers, got {value!r}") from None
    if shape is None:
        if arr.ndim == 2 and 1 in arr.shape:
            arr = arr.ravel()  # OpenCV stores vectors as 1xN or Nx1 matrices
        if arr.ndim != 1:
            raise FileFormatError(path, f"camera {camera!r}: {key} must be a list of numbers, got shape {arr.shape}")
    elif arr.size == math.prod(shape) and arr.shape != shape and (arr.ndim == 1 or 1 in arr.shape):
        arr = arr.reshape(shape)  # column or row vectors of the right length
    if shape is not None and arr.shape != shape:
        raise FileFormatError(
            path,
            f"camera {camera!r}: {key} must have shape "
            f"{'x'.join(map(str, shape))}, got {'x'.join(map(str, arr.shape))}",
        )
    if not np.all(np.isfinite(arr)):
        raise FileFormatError(path, f"camera {camera!r}: {key} has a non-finite value")
    return arr


def _make_camera(path, name, size, K, dist, R, t) -> Camera:
    size = _array(path, name, "size", size, (2,))
    if np.any(size <= 0) or np.any(size != np.round(size)):
        raise FileFormatError(
            path, f"camera {name!r}: image size must be two positive integers (W, H), got {size.tolist()}"
        )
    K = _array(path, name, "K", K, (3, 3))
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise FileFormatError(
            path, f"camera {name!r}: focal length must be positive, got fx={K[0, 0]:g}, fy={K[1, 1]:g}"
        )
    dist = _array(path, name, "distortion", dist, None)
    if dist.size not in DISTORTION_LENGTHS:
        raise FileFormatError(
            path, f"camera {name!r}: distortion must have 4, 5, 8, 12 or 14 coefficients (OpenCV), got {dist.size}"
        )
    R = _array(path, name, "rotation", R, (3, 3))
    if not is_rotation(R):
        raise FileFormatError(path, f"camera {name!r}: rotation is not a rotation matrix (RᵀR ≠ I or det ≤ 0)")
    t = _array(path, name, "translation", t, (3,))
    try:
        return Camera(name, (int(size[0]), int(size[1])), K, dist, R, t)
    except PipelineError as exc:
        raise FileFormatError(path, str(exc)) from None


def _rodrigues(path, name, key, value) -> np.ndarray:
    rvec = _array(path, name, key, value, (3,))
    return cv2.Rodrigues(rvec)[0]


def _unique_names(path, names):
    seen = set()
    for name in names:
        if name in seen:
            raise FileFormatError(path, f"camera name {name!r} appears twice")
        seen.add(name)


# --- Pose2Sim / Anipose TOML ----------------------------------------------------------------

_TOML_KEYS = ("size", "matrix", "distortions", "rotation", "translation")


def read_toml(path) -> list[Camera]:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        line = re.search(r"line (\d+)", str(exc))
        raise FileFormatError(path, f"not valid TOML: {exc}", line=int(line.group(1)) if line else None) from None
    except UnicodeDecodeError:
        raise FileFormatError(path, "not a text file") from None
    cameras = []
    for section, table in data.items():
        if section == "metadata" or not isinstance(table, dict):
            continue
        name = str(table.get("name", section))
        missing = [k for k in _TOML_KEYS if k not in table]
        if missing:
            raise FileFormatError(path, f"camera [{section}]: missing key(s) {', '.join(missing)}")
        if table.get("fisheye", False):
            raise FileFormatError(
                path,
                f"camera {name!r}: fisheye calibrations are not supported (only the OpenCV pinhole + distortion model)",
            )
        R = _rodrigues(path, name, "rotation", table["rotation"])
        cameras.append(
            _make_camera(path, name, table["size"], table["matrix"], table["distortions"], R, table["translation"])
        )
    if not cameras:
        raise FileFormatError(
            path, "no camera tables (expected [name] tables with size, matrix, distortions, rotation, translation)"
        )
    _unique_names(path, [c.name for c in cameras])
    return cameras


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key)


def _toml_floats(values) -> str:
    return "[ " + ", ".join(repr(float(v)) for v in values) + "]"


def format_toml(cameras) -> str:
    """Pose2Sim ``Calib.toml`` text (readable by Pose2Sim and Anipose)."""
    lines = []
    for cam in cameras:
        if cam.name == "metadata":
            raise PipelineError("a camera may not be called 'metadata' in a Calib.toml")
        matrix = "[ " + ", ".join(_toml_floats(row) for row in cam.K) + "]"
        dist = cam.dist if cam.dist.size else np.zeros(4)
        lines += [
            f"[{_toml_key(cam.name)}]",
            f"name = {json.dumps(cam.name)}",
            f"size = {_toml_floats(cam.size)}",
            f"matrix = {matrix}",
            f"distortions = {_toml_floats(dist)}",
            f"rotation = {_toml_floats(cam.rvec)}",
            f"translation = {_toml_floats(cam.t)}",
            "fisheye = false",
            "",
        ]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    return "\n".join(lines)


# --- EasyMocap intri.yml / extri.yml --------------------------------------------------------


def _easymocap_paths(path):
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    suffix = path.suffix if not path.is_dir() else ".yml"
    intri, extri = folder / f"intri{suffix}", folder / f"extri{suffix}"
    for p in (intri, extri):
        if not p.is_file():
            raise FileFormatError(
                p, "EasyMocap calibration needs both intri.yml and extri.yml in the same directory; this one is missing"
            )
    return intri, extri


def _open_storage(path):
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        message = str(exc).strip().splitlines()[-1] if str(exc).strip() else "unreadable"
        raise FileFormatError(path, f"not an OpenCV FileStorage YAML file: {message}") from None
    if not fs.isOpened():
        raise FileFormatError(path, "cannot be opened as an OpenCV FileStorage file")
    return fs


def _storage_names(fs, path):
    node = fs.getNode("names")
    if node.empty() or not node.isSeq():
        raise FileFormatError(path, "missing the 'names' list of cameras")
    names = []
    for i in range(node.size()):
        item = node.at(i)
        # EasyMocap writes numeric names such as "01" quoted; tolerate bare numbers too.
        names.append(item.string() if item.isString() else f"{item.real():g}")
    return names


def _storage_matrix(fs, path, name, key, required=True):
    node = fs.getNode(key)
    if node.empty():
        if required:
            raise FileFormatError(path, f"camera {name!r}: missing {key}")
        return None
    mat = node.mat()
    if mat is None:
        if node.isSeq() or node.isReal() or node.isInt():
            return (
                np.array([node.at(i).real() for i in range(node.size())]) if node.isSeq() else np.array([node.real()])
            )
        raise FileFormatError(path, f"camera {name!r}: {key} is not a matrix")
    return np.asarray(mat, dtype=float)


def _storage_int(fs, key):
    node = fs.getNode(key)
    if node.empty():
        return None
    return node.real()


def read_easymocap(path, image_size=None) -> list[Camera]:
    intri_path, extri_path = _easymocap_paths(path)
    intri, extri = _open_storage(intri_path), _open_storage(extri_path)
    try:
        names = _storage_names(intri, intri_path)
        if not names:
            raise FileFormatError(intri_path, "the 'names' list is empty")
        _unique_names(intri_path, names)
        cameras = []
        for name in names:
            K = _storage_matrix(intri, intri_path, name, f"K_{name}")
            dist = _storage_matrix(intri, intri_path, name, f"dist_{name}", required=False)
            dist = np.zeros(5) if dist is None else dist
            h, w = _storage_int(intri, f"H_{name}"), _storage_int(intri, f"W_{name}")
            if h is None or w is None or h <= 0 or w <= 0:
                if image_size is None:
                    raise FileFormatError(
                        intri_path, f"camera {name!r}: no image size (H_{name}/W_{name}); pass image_size=(W, H)"
                    )
                w, h = image_size
            rvec = _storage_matrix(extri, extri_path, name, f"R_{name}", required=False)
            if rvec is not None:
                R = _rodrigues(extri_path, name, f"R_{name}", rvec)
            else:
                R = _storage_matrix(extri, extri_path, name, f"Rot_{name}", required=False)
                if R is None:
                    raise FileFormatError(
                        extri_path, f"camera {name!r}: missing R_{name} (Rodrigues) or Rot_{name} (matrix)"
                    )
            t = _storage_matrix(extri, extri_path, name, f"T_{name}")
            # Extrinsic problems must name extri.yml, the rest intri.yml.
            R = _array(extri_path, name, "rotation", R, (3, 3))
            if not is_rotation(R):
                raise FileFormatError(
                    extri_path, f"camera {name!r}: rotation is not a rotation matrix (RᵀR ≠ I or det ≤ 0)"
                )
            t = _array(extri_path, name, f"T_{name}", t, (3,))
            cameras.append(_make_camera(intri_path, name, (w, h), K, dist, R, t))
        return cameras
    finally:
        intri.release()
        extri.release()


def _storage_text(write):
    fs = cv2.FileStorage("calib.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    write(fs)
    return fs.releaseAndGetString()


def _write_names(fs, cameras):
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for cam in cameras:
        fs.write("", cam.name)
    fs.endWriteStruct()


def write_easymocap(path, cameras) -> None:
    """Write ``intri.yml`` and ``extri.yml`` into the directory ``path`` (or beside it)."""
    path = Path(path)
    folder = path.parent if path.suffix.lower() in (".yml", ".yaml") else path
    for cam in cameras:
        if not re.match(r"^[A-Za-z0-9_]+$", cam.name):
            raise PipelineError(f"camera name {cam.name!r} cannot be an EasyMocap key (letters, digits and _ only)")

    def intri(fs):
        _write_names(fs, cameras)
        for cam in cameras:
            fs.write(f"K_{cam.name}", cam.K)
            # EasyMocap's own writer insists on 5 coefficients; k3 = 0 is the same lens.
            dist = np.pad(cam.dist, (0, max(0, 5 - cam.dist.size)))
            fs.write(f"dist_{cam.name}", dist.reshape(1, -1))
            fs.write(f"H_{cam.name}", cam.height)
            fs.write(f"W_{cam.name}", cam.width)

    def extri(fs):
        _write_names(fs, cameras)
        for cam in cameras:
            fs.write(f"R_{cam.name}", cam.rvec.reshape(3, 1))
            fs.write(f"Rot_{cam.name}", cam.R)
            fs.write(f"T_{cam.name}", cam.t.reshape(3, 1))

    folder.mkdir(parents=True, exist_ok=True)
    write_text_atomic(folder / "intri.yml", _storage_text(intri))
    write_text_atomic(folder / "extri.yml", _storage_text(extri))


# --- our JSON -------------------------------------------------------------------------------


def camera_to_dict(cam: Camera) -> dict:
    return {
        "name": cam.name,
        "size": list(cam.size),
        "K": cam.K.tolist(),
        "dist": cam.dist.tolist(),
        "R": cam.R.tolist(),
        "t": cam.t.tolist(),
    }


def write_json(path, cameras) -> None:
    doc = {
        "format": JSON_FORMAT,
        "version": JSON_VERSION,
        "world": "Z-up metres, floor z = 0; x_cam = R X + t; pixel centres at integers",
        "cameras": [camera_to_dict(c) for c in cameras],
    }
    write_text_atomic(path, json.dumps(doc, indent=1) + "\n")


def read_json(path) -> list[Camera]:
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise FileFormatError(path, f"not valid JSON: {exc.msg}", line=exc.lineno) from None
    if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT:
        raise FileFormatError(path, f'not a calibration JSON (expected "format": "{JSON_FORMAT}")')
    version = doc.get("version")
    if version != JSON_VERSION:
        raise FileFormatError(
            path, f"unsupported calibration JSON version {version!r} (this program reads version {JSON_VERSION})"
        )
    entries = doc.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise FileFormatError(path, 'missing or empty "cameras" list')
    cameras = []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise FileFormatError(path, f"camera #{i}: not an object")
        name = str(entry.get("name", f"#{i}"))
        missing = [k for k in ("name", "size", "K", "dist", "R", "t") if k not in entry]
        if missing:
            raise FileFormatError(path, f"camera {name!r}: missing key(s) {', '.join(missing)}")
        cameras.append(_make_camera(path, name, entry["size"], entry["K"], entry["dist"], entry["R"], entry["t"]))
    _unique_names(path, [c.name for c in cameras])
    return cameras


# --- Qualisys (QTM) -------------------------------------------------------------------------


def _is_qualisys(path: Path) -> bool:
    """Whether ``path`` is an XML file whose root element is ``<calibration>``."""
    if not path.is_file():
        return False
    try:
        with open(path, "rb") as handle:
            head = handle.read(4096).decode("ascii", errors="replace")
    except OSError:
        return False
    start = re.search(r"<(?![?!])([A-Za-z_][\w.-]*)", head)  # the first element, past <?xml ?> and comments
    return bool(start) and start.group(1) == "calibration"


def _qualisys_number(path, camera, element, key) -> float:
    if element is None:
        raise FileFormatError(path, f"camera {camera!r}: missing <{key.split('.')[0]}> element")
    attr = key.split(".")[1]
    value = element.get(attr)
    if value is None:
        raise FileFormatError(path, f"camera {camera!r}: <{element.tag}> has no {attr!r} attribute")
    try:
        number = float(value)
    except ValueError:
        raise FileFormatError(path, f"camera {camera!r}: {element.tag}.{attr} is not a number: {value!r}") from None
    if not math.isfinite(number):
        raise FileFormatError(path, f"camera {camera!r}: {element.tag}.{attr} is not finite")
    return number


def _qualisys_fov(path, name, cam, tag):
    """(left, top, right, bottom) of a field-of-view element, in video pixels, inclusive."""
    element = cam.find(tag)
    return tuple(_qualisys_number(path, name, element, f"{tag}.{k}") for k in ("left", "top", "right", "bottom"))


def read_qualisys(path) -> list[Camera]:
    """Cameras of a Qualisys Track Manager calibration export (XML, ``<calibration>`` root).

    QTM's conventions, and what becomes of them here:

    - ``<intrinsic>`` is in sub-pixel sensor units: the sensor spans ``sensorMinU …
      sensorMaxU`` for the full video field of view ``<fov_video_max>``, so one video pixel
      is ``(sensorMaxU − sensorMinU) / (right − left)`` units (64 on current cameras). The
      focal lengths and principal point are divided by it; the principal point is then
      taken relative to the recorded field of view ``<fov_video>`` (a cropped video starts
      at its ``left``/``top``). The image size is that field of view, bounds inclusive.
    - Distortion ``radialDistortion1, 2``, ``tangentalDistortion1, 2`` and
      ``radialDistortion3`` are OpenCV's ``k1 k2 p1 p2 k3`` on normalised coordinates, as
      they are.
    - ``<transform>`` gives the camera's position (x, y, z, millimetres) and its rotation
      ``r11 … r33`` in the world; a Qualisys camera looks down its own −z with +y up. So
      ``R = diag(1, −1, −1) · [r_ij]`` and ``t = −R · position / 1000`` in this product's
      ``x_cam = R X + t`` (metres), the world kept as QTM's (Z up).

    Inactive cameras (``active="0"``) are left out. A camera mounted rotated
    (``viewrotation`` other than 0) is refused: its video is turned relative to the sensor.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise FileFormatError(path, f"not valid XML: {exc}", line=exc.position[0]) from None
    if root.tag != "calibration":
        raise FileFormatError(path, f"not a Qualisys calibration (root element <{root.tag}>, expected <calibration>)")
    cameras = []
    for i, cam in enumerate(root.findall("cameras/camera")):
        name = cam.get("serial") or f"#{i}"
        if cam.get("active", "1").strip() == "0":
            continue
        if cam.get("viewrotation", "0").strip() not in ("0", ""):
            raise FileFormatError(
                path, f"camera {name!r}: viewrotation {cam.get('viewrotation')} (a rotated camera) is not supported"
            )
        left, top, right, bottom = _qualisys_fov(path, name, cam, "fov_video")
        max_left, max_top, max_right, max_bottom = _qualisys_fov(path, name, cam, "fov_video_max")
        intr = cam.find("intrinsic")
        get = lambda key, el=intr: _qualisys_number(path, name, el, f"intrinsic.{key}")  # noqa: E731
        if max_right <= max_left or max_bottom <= max_top:
            raise FileFormatError(path, f"camera {name!r}: <fov_video_max> is empty")
        per_px_u = (get("sensorMaxU") - get("sensorMinU")) / (max_right - max_left)
        per_px_v = (get("sensorMaxV") - get("sensorMinV")) / (max_bottom - max_top)
        if not (per_px_u > 0 and per_px_v > 0):
            raise FileFormatError(path, f"camera {name!r}: the sensor range (sensorMin/Max) is empty")
        K = np.array(
            [
                [
                    get("focalLengthU") / per_px_u,
                    get("skew") / per_px_u if intr.get("skew") else 0.0,
                    get("centerPointU") / per_px_u - (left - max_left),
                ],
                [0.0, get("focalLengthV") / per_px_v, get("centerPointV") / per_px_v - (top - max_top)],
                [0.0, 0.0, 1.0],
            ]
        )
        dist = [
            get("radialDistortion1"),
            get("radialDistortion2"),
            get("tangentalDistortion1"),
            get("tangentalDistortion2"),
            get("radialDistortion3"),
        ]
        transform = cam.find("transform")
        number = lambda key, el=transform: _qualisys_number(path, name, el, f"transform.{key}")  # noqa: E731
        rotation = np.array([[number(f"r{i}{j}") for j in (1, 2, 3)] for i in (1, 2, 3)])
        position = np.array([number(k) for k in "xyz"]) / 1000.0
        R = _QUALISYS_TO_OPENCV @ rotation
        size = (right - left + 1, bottom - top + 1)
        cameras.append(_make_camera(path, name, size, K, dist, R, -R @ position))
    if not cameras:
        raise FileFormatError(path, "no active <camera> in <cameras>")
    _unique_names(path, [c.name for c in cameras])
    return cameras
