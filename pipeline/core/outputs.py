"""Where a verb may write its output, so that nothing of the user's is ever lost.

The rules, the same for every verb and for the Blender add-on:

- a path that does not exist yet, or an empty folder, is accepted;
- an existing file is replaced only with ``overwrite`` (``--overwrite``);
- a non-empty folder is replaced only with ``overwrite`` and only when its marker file
  (:data:`MARKER`) says that the same verb made it; a folder without the marker (the
  user's own, or an output of a version from before markers) is never replaced;
- a file where a folder is wanted, or a folder where a file is wanted, is refused.

Every refusal is a :class:`PipelineError` of one line naming the path, what is wrong and
how to proceed, raised before any work starts and before anything is touched.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

from .errors import PipelineError
from .fileio import atomic_directory, write_text_atomic

MARKER = ".made_by.json"
MARKER_FORMAT = "pipeline-output"
MARKER_VERSION = 1

# the verbs whose output is a folder, as their markers name them (also the add-on's jobs)
VERB_ACTOR_BUILD = "actor build"
VERB_ACTOR_FIT = "actor fit"
VERB_TRAIN = "train"
VERB_RENDER = "render"
VERB_CAPTURE = "capture"
VERB_DEMO = "demo"


def made_by(folder) -> str | None:
    """The verb that the marker in ``folder`` names, or None (no marker, or not ours)."""
    try:
        data = json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != MARKER_FORMAT or not isinstance(data.get("made_by"), str):
        return None
    return data["made_by"]


def write_marker(folder, verb: str) -> None:
    """Say in ``folder`` that ``verb`` made it (what lets a later ``--overwrite`` replace it)."""
    text = json.dumps({"format": MARKER_FORMAT, "format_version": MARKER_VERSION, "made_by": verb}) + "\n"
    write_text_atomic(Path(folder) / MARKER, text)


def is_empty_folder(folder) -> bool:
    """True for a folder holding nothing, or only its marker."""
    return all(child.name == MARKER for child in Path(folder).iterdir())


def _check_parent(path: Path, flag: str) -> None:
    """The nearest existing folder above ``path`` must be a writable folder (missing ones
    in between are created by the writer)."""
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise PipelineError(f"{path}: {parent} is a file, not a folder; choose another {flag}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise PipelineError(f"{path}: the folder {parent} is not writable; choose another {flag}")


def check_output_file(path, overwrite: bool = False, flag: str = "--out", hint: str = "pass --overwrite") -> Path:
    """Refuse ``path`` as an output file unless it is new, or an existing file and ``overwrite``.
    ``flag`` and ``hint`` name the setting and how to replace in the message (the add-on
    has fields and boxes, not flags)."""
    path = Path(path)
    if path.is_dir():
        raise PipelineError(f"{path} is a folder, expected a file; choose a file name for {flag}")
    _check_parent(path, flag)
    if path.exists() and not overwrite:
        raise PipelineError(f"{path} exists; to replace it {hint}, or choose another {flag}")
    return path


def check_output_dir(
    path, verb: str, overwrite: bool = False, flag: str = "--out", hint: str = "pass --overwrite"
) -> Path:
    """Refuse ``path`` as the output folder of ``verb`` unless the rules above allow it
    (``flag``, ``hint``: as for :func:`check_output_file`)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PipelineError(f"{path} is a file, expected a folder; choose another {flag}")
    _check_parent(path, flag)
    if not path.exists() or is_empty_folder(path):
        return path
    owner = made_by(path)
    if owner is None:
        raise PipelineError(
            f"{path} is not empty and was not made by '{verb}' (no {MARKER} in it; it may be your own "
            f"folder or an earlier version's output), so it is never replaced: remove it yourself or "
            f"choose another {flag}"
        )
    if owner != verb:
        raise PipelineError(f"{path} was made by '{owner}', not '{verb}'; choose another {flag}")
    if not overwrite:
        raise PipelineError(f"{path} holds an earlier '{verb}' output; to replace it {hint}, or choose another {flag}")
    return path


def check_resumable_dir(path, verb: str, flag: str = "--out") -> Path:
    """Refuse ``path`` as the folder of a ``verb`` that adds to its own earlier output (and
    never removes anything it did not make) unless it is new, empty, or marked as that
    verb's; an accepted folder gets its marker."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise PipelineError(f"{path} is a file, expected a folder; choose another {flag}")
    _check_parent(path, flag)
    if path.exists() and not is_empty_folder(path) and made_by(path) != verb:
        raise PipelineError(
            f"{path} is not empty and was not made by '{verb}' (no {MARKER} in it), so nothing is written "
            f"into it: remove it yourself or choose another {flag}"
        )
    path.mkdir(parents=True, exist_ok=True)
    if made_by(path) != verb:
        write_marker(path, verb)
    return path


@contextlib.contextmanager
def output_directory(path, verb: str, overwrite: bool = False, flag: str = "--out"):
    """:func:`check_output_dir`, then a temporary folder that becomes ``path`` (with its
    marker) only on success. The rule is checked again just before the replacement: a
    long job's folder may have gained the user's files meanwhile."""
    check_output_dir(path, verb, overwrite, flag)
    with atomic_directory(path) as tmp:
        yield tmp
        write_marker(tmp, verb)
        check_output_dir(path, verb, overwrite, flag)


_BLEND_MAGIC = (b"BLENDER", b"\x1f\x8b", b"\x28\xb5\x2f\xfd")  # plain, gzip- and zstd-compressed .blend


def check_blend_target(path, flag: str = "--blend") -> Path:
    """Refuse ``path`` as a .blend to create or update unless it ends in .blend, its folder
    exists and is writable, and, when it exists, it is a Blender file (which is updated in
    place, keeping everything in it, not replaced)."""
    path = Path(path)
    if path.suffix.lower() != ".blend":
        raise PipelineError(f"{path}: {flag} needs a .blend file name")
    if path.is_dir():
        raise PipelineError(f"{path} is a folder, expected a .blend file; choose another {flag}")
    if not path.parent.is_dir():
        raise PipelineError(f"{path}: the folder {path.parent} does not exist; create it or choose another {flag}")
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise PipelineError(f"{path}: the folder {path.parent} is not writable; choose another {flag}")
    if path.exists():
        try:
            with path.open("rb") as handle:
                head = handle.read(8)
        except OSError as exc:
            raise PipelineError(f"{path}: cannot be read ({exc.strerror}); choose another {flag}") from None
        if not head.startswith(_BLEND_MAGIC):
            raise PipelineError(f"{path} exists and is not a Blender file; choose another {flag}")
        if not os.access(path, os.W_OK):
            raise PipelineError(f"{path} is not writable; choose another {flag}")
    return path
