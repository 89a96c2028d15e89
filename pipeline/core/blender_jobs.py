"""Start Blender worker functions (``blender_addon.*``) in a child interpreter.

bpy can crash the process it runs in; running it in a child keeps the pipeline's own
process alive and lets it report the failure as an ordinary error. The child is this
interpreter (``python -m blender_addon.batch``) when it has the bpy module, as the
project's .venv does; otherwise a Blender executable, named by the ``BLENDER_BINARY_ENV``
variable (the add-on sets it to the Blender that started the pipeline), runs the same
entry point in the background: Blender's own Python has no bpy module to import.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from .errors import PipelineError

REPO_ROOT = Path(__file__).resolve().parents[2]
RESULT_MARK = "@@BLENDER-RESULT@@"
BLENDER_BINARY_ENV = "SILHOUETTE_MOCAP_BLENDER"


def job_command(target: str, kwargs_json: str) -> list[str]:
    """The command line of one Blender job: this interpreter with bpy, or Blender itself."""
    if importlib.util.find_spec("bpy") is not None:
        return [sys.executable, "-m", "blender_addon.batch", target, kwargs_json]
    binary = os.environ.get(BLENDER_BINARY_ENV, "")
    if not binary:
        raise PipelineError(
            f"this Python ({sys.executable}) has no bpy module to run the Blender job {target}: "
            f"set {BLENDER_BINARY_ENV} to a Blender 5.0 executable, or use an interpreter with "
            "bpy 5.0.1 (requirements.txt)"
        )
    # Blender ignores PYTHONPATH unless told otherwise, so the paths go in the expression;
    # os._exit hands batch's exit code back (Blender would exit 0 after the expression).
    paths = [str(REPO_ROOT), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    expr = (
        f"import os, sys; sys.path[:0] = {paths!r}; from blender_addon.batch import main; "
        f"code = main({[target, kwargs_json]!r}); sys.stdout.flush(); sys.stderr.flush(); os._exit(code)"
    )
    return [binary, "--background", "--factory-startup", "--python-exit-code", "1", "--python-expr", expr]


def run_blender_job(target: str, timeout: float | None = None, echo: bool = True, **kwargs):
    """Call ``blender_addon.<module>.<function>(**kwargs)`` in a child; return its result.

    ``target`` is ``"module:function"``. The child's progress output is passed through
    when ``echo``; a failure becomes a :class:`PipelineError` carrying its last lines.
    """
    command = job_command(target, json.dumps(kwargs))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    with tempfile.TemporaryDirectory(prefix="mocap-blender-user-") as user:
        # User folders of the job's own: a job resets to factory settings, and Blender then
        # removes the wheels of every extension not enabled there from the user's extensions
        # folder, including those of the running extension that started this pipeline.
        env["BLENDER_USER_RESOURCES"] = user
        env["BLENDER_USER_EXTENSIONS"] = os.path.join(user, "extensions")
        proc = subprocess.Popen(
            command, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise PipelineError(f"Blender job {target} did not finish within {timeout} s") from None
    result = None
    for line in out.splitlines():
        if line.startswith(RESULT_MARK):
            result = json.loads(line[len(RESULT_MARK) :])
        elif echo and line.strip() and not line.startswith(("Warning: ", "EGL")):
            print(line, file=sys.stderr)
    if proc.returncode != 0:
        messages = [ln for ln in err.splitlines() if ln.startswith("error: ")]
        if messages:
            raise PipelineError(messages[-1][len("error: ") :])
        tail = "\n".join(err.strip().splitlines()[-8:])
        raise PipelineError(f"Blender job {target} failed (exit code {proc.returncode}):\n{tail}")
    return result
