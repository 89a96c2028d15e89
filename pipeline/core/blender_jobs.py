"""Start Blender worker functions (``blender_addon.*``) in a child interpreter.

bpy can crash the process it runs in; running it in a child keeps the pipeline's own
process alive and lets it report the failure as an ordinary error.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from .errors import PipelineError

REPO_ROOT = Path(__file__).resolve().parents[2]
RESULT_MARK = "@@BLENDER-RESULT@@"


def run_blender_job(target: str, timeout: float | None = None, echo: bool = True, **kwargs):
    """Call ``blender_addon.<module>.<function>(**kwargs)`` in a child; return its result.

    ``target`` is ``"module:function"``. The child's progress output is passed through
    when ``echo``; a failure becomes a :class:`PipelineError` carrying its last lines.
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.Popen(
        [sys.executable, "-m", "blender_addon.batch", target, json.dumps(kwargs)],
        cwd=REPO_ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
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
