"""Run one Blender worker function in this process: the pipeline's door into bpy.

``python -m blender_addon.batch MODULE:FUNCTION JSON_KWARGS`` imports
``blender_addon.MODULE`` (with the real bpy module), calls FUNCTION(**kwargs) and prints
its JSON-serialisable result on a line starting with ``RESULT_MARK``. The pipeline starts
it as a child process (``pipeline.core.blender_jobs``) so that a crash inside Blender ends the
child, not the command the user ran. Errors the worker raises on purpose
(``PipelineError``) are printed as one ``error:`` line and exit code 2.
"""

import importlib
import json
import sys

RESULT_MARK = "@@BLENDER-RESULT@@"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2 or ":" not in argv[0]:
        print("usage: python -m blender_addon.batch MODULE:FUNCTION JSON_KWARGS", file=sys.stderr)
        return 2
    module_name, function_name = argv[0].split(":", 1)
    kwargs = json.loads(argv[1])
    module = importlib.import_module(f"{__package__}.{module_name}")
    try:
        result = getattr(module, function_name)(**kwargs)
    except Exception as exc:  # noqa: BLE001 - only the pipeline's own errors are expected
        if type(exc).__name__ in ("PipelineError", "FileFormatError"):
            print(f"error: {exc}", file=sys.stderr)
            return 2
        raise
    print(RESULT_MARK + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
