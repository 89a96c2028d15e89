"""Helpers the tests share: the real bpy module and the CLI run in child interpreters.

bpy work runs in a child (``run_bpy``) so that a segfault inside Blender fails that one
test instead of killing the whole run.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import pytest

REPO = Path(__file__).resolve().parents[2]
ASSETS = REPO / "assets"
RESULT_MARK = "@@RESULT@@"

_PRELUDE = f"""
import json as _json, sys as _sys
_sys.path[:0] = [{str(REPO)!r}, {str(REPO / "tests")!r}]
def emit(value):
    print({RESULT_MARK!r} + _json.dumps(value), flush=True)
"""


def run_bpy(script: str, timeout: float = 300, args=(), env=None):
    """Run ``script`` with the real bpy module in a fresh interpreter.

    The script calls ``emit(obj)`` to hand back a JSON value, which is returned. A
    non-zero exit (a Python error or a crash inside Blender) fails the calling test with
    the child's output.
    """
    code = _PRELUDE + "\nimport bpy\n" + textwrap.dedent(script)
    proc = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1", **(env or {})},
    )
    if proc.returncode != 0:
        pytest.fail(
            f"bpy child exited with {proc.returncode}\n--- stdout\n{proc.stdout[-4000:]}"
            f"\n--- stderr\n{proc.stderr[-4000:]}"
        )
    results = [line[len(RESULT_MARK) :] for line in proc.stdout.splitlines() if line.startswith(RESULT_MARK)]
    return json.loads(results[-1]) if results else None


def run_cli(*args, timeout: float = 600, cwd=None):
    """Run ``python -m pipeline ARGS`` and return the completed process."""
    return subprocess.run(
        [sys.executable, "-m", "pipeline", *map(str, args)],
        cwd=cwd or REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )


def assert_refused(proc, *words):
    """A command refused as the pipeline refuses: exit code 2 and one ``error:`` line that
    says ``words``, no traceback."""
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def users_folder(path, text="my notes"):
    """A folder of the user's own: ``notes.txt`` in it."""
    path.mkdir(parents=True)
    (path / "notes.txt").write_text(text)
    return path


def ok(proc):
    """A command that succeeded; its output in the assertion message when it did not."""
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


def process_running(pid) -> bool:
    """Alive and not a zombie (one whose new parent has not reaped it yet is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def write_masks(dataset, folder, limit):
    """The first ``limit`` frames of a rendered dataset's masks as a ``--masks`` folder."""
    for cam in dataset.camera_names:
        (folder / cam).mkdir(parents=True)
        for fid, mask in list(zip(dataset.frame_ids, dataset.masks(cam)))[:limit]:
            cv2.imwrite(str(folder / cam / f"{int(fid):05d}.png"), mask)


# The flat background of the colour walk (``render_colour_walk``): RGB, and as OpenCV
# writes it
WALK_BACKGROUND = "#6a7f8c"
WALK_BACKGROUND_BGR = (140, 127, 106)


def render_colour_walk(actor, calibration, out, frames):
    """``frames`` of the bundled walk (CMU 02_01) rendered in colour over a flat background
    at 1/16 scale, a stand-in for footage; returns the rendered dataset."""
    from pipeline.render.dataset import open_dataset

    walk = ASSETS / "cmu" / "02_01.amc"
    ok(
        run_cli(
            "render",
            "--actor",
            actor,
            "--cameras",
            calibration,
            "--out",
            out,
            "--motion",
            walk,
            "--frames",
            frames,
            "--scale",
            "0.0625",
            "--rgb",
            "--background",
            WALK_BACKGROUND,
        )  # fmt: skip
    )
    return open_dataset(out)


def _closure(name: str, seen: set[str]) -> set[str]:
    """``name`` and every distribution it requires (requirements of extras skipped)."""
    key = re.sub(r"[-_.]+", "-", name).lower()
    if key not in seen:
        seen.add(key)
        for req in importlib.metadata.distribution(name).requires or []:
            if "extra ==" not in req:
                _closure(re.match(r"[A-Za-z0-9_.\-]+", req).group(0), seen)
    return seen


def linked_venv(root, *distributions):
    """A new virtual environment holding only ``distributions`` and what they require,
    linked from this environment's site-packages; its interpreter's path."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True, timeout=120)
    (site,) = (Path(root) / "lib").glob("python3.*/site-packages")
    names = set()
    for name in distributions:
        _closure(name, names)
    for name in sorted(names):
        dist = importlib.metadata.distribution(name)
        for top in {f.parts[0] for f in dist.files if f.parts[0] not in ("..", "__pycache__")}:
            source = dist.locate_file(top)
            if source.exists() and not (site / top).exists():
                (site / top).symlink_to(source)
    return Path(root) / "bin" / "python"
