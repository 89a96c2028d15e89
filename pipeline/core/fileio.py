"""Writing files so that a kill never leaves a half-written result behind."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from .errors import FileFormatError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **kwargs):
    """Open a temporary file beside ``path``; rename it over ``path`` only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        with os.fdopen(fd, mode, **kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path, text: str) -> None:
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)


@contextlib.contextmanager
def atomic_directory(path):
    """Yield a temporary directory beside ``path``; it becomes ``path`` only on success.

    An existing ``path`` is replaced as a whole, so readers see either the old result or
    the new one, never a mixture. It does not ask whether ``path`` may be replaced: a
    verb's output folder goes through :func:`pipeline.core.outputs.output_directory`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            old = tmp.with_name(f"{tmp.name}.old")  # beside the unique temporary: never a name of the user's
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_versioned_json(path, format_name: str, version: int, made_by: str, oldest: int | None = None) -> dict:
    """A JSON file that names its format and version, checked; errors name the file.
    ``oldest``: the earliest version still read (default: only ``version``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(path, f"missing; not made by {made_by}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(
            path, f"not valid JSON ({getattr(exc, 'msg', exc)})", getattr(exc, "lineno", None)
        ) from None
    if not isinstance(data, dict) or data.get("format") != format_name:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise FileFormatError(path, f"format is {found!r}, expected {format_name!r}")
    found = data.get("format_version")
    oldest = version if oldest is None else oldest
    if not isinstance(found, int) or isinstance(found, bool) or not oldest <= found <= version:
        reads = f"version {version}" if oldest == version else f"versions {oldest} to {version}"
        raise FileFormatError(path, f"format version {found} is not supported (this pipeline reads {reads})")
    return data
