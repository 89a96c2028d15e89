"""How the add-on starts the pipeline as a child process: which interpreter, with which
``PYTHONPATH`` and environment.

The pipeline needs SciPy, scikit-learn and OpenCV. Installed from the zip, the extension
brings them as wheels, which Blender installs into the user extensions' site-packages and
puts on its own ``sys.path``; a child interpreter knows nothing of that, so Blender's own
Python (``sys.executable``) is started with the extension's root (``pipeline`` and
``blender_addon`` import as top-level packages there) and that site-packages on
``PYTHONPATH``. Run from a repository checkout, the checkout's ``.venv`` is the default
instead. The pipeline's own Blender jobs need bpy: the child gets Blender's executable
(``bpy.app.binary_path``) in an environment variable for when its interpreter has no bpy
module (:mod:`pipeline.core.blender_jobs`).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import bpy

from ._core import pipeline_module


def package_root() -> Path:
    """The folder holding ``pipeline`` and ``blender_addon`` (repo root or extension dir)."""
    return Path(__file__).resolve().parents[1]


def default_python() -> str:
    """The checkout's ``.venv`` when there is one, else Blender's own interpreter."""
    root = package_root()
    for candidate in (root / ".venv" / "bin" / "python", root / ".venv" / "Scripts" / "python.exe"):
        if candidate.exists():
            return str(candidate)
    return sys.executable


def wheels_site_packages() -> list[str]:
    """Where Blender installed the extensions' wheels, if it did (the layout of
    ``addon_utils._initialize_extensions_site_packages``)."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    local = Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib" / version / "site-packages"
    return [str(local)] if local.is_dir() else []


def environment(python: str) -> dict:
    """The child's environment for running ``python -m pipeline …``."""
    env = dict(os.environ)
    paths = [str(package_root())]
    if (package_root() / "wheels").is_dir() and os.path.abspath(python) == os.path.abspath(sys.executable):
        # Installed from the zip, on Blender's own Python: the wheels are the only SciPy and
        # OpenCV it has. Another interpreter (the preference, a checkout's .venv) brings its
        # own packages, which other extensions' wheels must not shadow.
        paths += wheels_site_packages()
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [*paths, env.get("PYTHONPATH")]))
    if bpy.app.binary_path:
        env[pipeline_module("core.blender_jobs").BLENDER_BINARY_ENV] = bpy.app.binary_path
    return env


def start(command: list[str], **kwargs) -> subprocess.Popen:
    """``subprocess.Popen`` of a pipeline command line (``command[0]`` the interpreter)."""
    return subprocess.Popen(command, cwd=str(package_root()), env=environment(command[0]), **kwargs)


def run(command: list[str], **kwargs) -> subprocess.CompletedProcess:
    """``subprocess.run`` of a pipeline command line, like :func:`start`."""
    return subprocess.run(command, cwd=str(package_root()), env=environment(command[0]), **kwargs)
