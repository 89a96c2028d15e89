"""Finds the pure pipeline package beside this add-on.

From the repository root the two packages are top level (``import pipeline``); installed
as an extension they are ``bl_ext.<repo>.<id>.pipeline`` and ``...blender_addon``, so the
package name of the pipeline is derived from ours rather than hard-coded.
"""

import importlib


def pipeline_module(name: str):
    parent = __package__.rpartition(".")[0]
    base = f"{parent}.pipeline" if parent else "pipeline"
    return importlib.import_module(f"{base}.{name}")


def expected_errors() -> tuple:
    """What an operator reports to the user instead of raising: bad files and impossible
    requests. Anything else is a bug and keeps its traceback."""
    return (pipeline_module("core.errors").PipelineError, OSError, UnicodeError)
