"""A trained pose estimator on disk: MODEL/model.json + MODEL/arrays.npz.

``model.json`` holds the format name and version, the method name (``--method`` of
``train``), the estimator's constructor parameters and a summary; ``arrays.npz`` every
fitted array (read with ``allow_pickle=False``: a model file cannot run code). The
directory is written atomically, so a killed ``train`` never leaves half a model.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from ..core import FileFormatError, PipelineError, atomic_directory
from .pose_estimator import METHODS, PoseEstimatorBase

MODEL_FORMAT = "mocap-pose-model"
MODEL_FORMAT_VERSION = 1
MODEL_JSON = "model.json"
MODEL_ARRAYS = "arrays.npz"


def _jsonable(value):
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        raise PipelineError(f"parameter value {value} cannot be stored in a model")
    return value


def save_model(estimator: PoseEstimatorBase, directory) -> Path:
    """Write a fitted estimator to ``directory`` (replaced as a whole)."""
    if not isinstance(estimator, PoseEstimatorBase) or estimator.method not in METHODS:
        raise PipelineError(f"cannot save {type(estimator).__name__}: not a pose estimator")
    state = estimator.get_state()
    params = {k: _jsonable(v) for k, v in estimator.get_params(deep=False).items()}
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "method": estimator.method,
        "params": params,
        "arrays": sorted(state),
        "summary": _jsonable(estimator.summary()),
    }
    directory = Path(directory)
    with atomic_directory(directory) as tmp:
        np.savez(tmp / MODEL_ARRAYS, **{k: np.asarray(v) for k, v in state.items()})
        (tmp / MODEL_JSON).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return directory


def read_model_info(directory) -> dict:
    """The validated contents of model.json."""
    path = Path(directory) / MODEL_JSON
    if not Path(directory).is_dir():
        raise FileFormatError(directory, "no such model directory")
    if not path.is_file():
        raise FileFormatError(path, "missing model description (is this a model directory made by `train`?)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        line = getattr(exc, "lineno", None)
        raise FileFormatError(path, f"not valid JSON ({exc.msg if hasattr(exc, 'msg') else exc})", line) from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise FileFormatError(path, f"not a pose model (format should be {MODEL_FORMAT!r})")
    version = meta.get("format_version")
    if not isinstance(version, int):
        raise FileFormatError(path, "format_version is missing or not an integer")
    if version > MODEL_FORMAT_VERSION:
        raise FileFormatError(
            path,
            f"model format version {version} is newer than this program "
            f"understands ({MODEL_FORMAT_VERSION}); update the program",
        )
    if version < MODEL_FORMAT_VERSION:
        raise FileFormatError(
            path,
            f"model format version {version} is older than this program's ({MODEL_FORMAT_VERSION}); retrain the model",
        )
    if meta.get("method") not in METHODS:
        raise FileFormatError(path, f"unknown method {meta.get('method')!r}; known: {', '.join(METHODS)}")
    if not isinstance(meta.get("params"), dict) or not isinstance(meta.get("arrays"), list):
        raise FileFormatError(path, "params or arrays entry missing")
    return meta


def load_model(directory) -> PoseEstimatorBase:
    """The estimator saved by :func:`save_model`, ready to ``predict``."""
    meta = read_model_info(directory)
    json_path = Path(directory) / MODEL_JSON
    cls = METHODS[meta["method"]]
    unknown = sorted(set(meta["params"]) - set(cls.parameter_names()))
    if unknown:
        raise FileFormatError(json_path, f"unknown parameter(s) for {meta['method']}: {', '.join(unknown)}")
    # JSON has no tuples; sequence parameters (parents, bone_weights) come back as tuples.
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["params"].items()}
    try:
        estimator = cls(**params)
    except TypeError as exc:
        raise FileFormatError(json_path, f"bad parameters: {exc}") from None
    path = Path(directory) / MODEL_ARRAYS
    if not path.is_file():
        raise FileFormatError(path, "missing model arrays")
    try:
        with np.load(path, allow_pickle=False) as npz:
            missing = [k for k in meta["arrays"] if k not in npz.files]
            if missing:
                raise FileFormatError(path, f"arrays missing: {', '.join(missing)}")
            arrays = {k: npz[k] for k in meta["arrays"]}
    except FileFormatError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise FileFormatError(path, f"corrupt or unreadable model arrays ({exc})") from None
    try:
        return estimator.set_state(arrays)
    except (KeyError, ValueError, IndexError, TypeError) as exc:
        raise FileFormatError(path, f"model arrays do not fit the {meta['method']} model ({exc})") from None
