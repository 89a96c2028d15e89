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
