"""Blender side of the motion-capture pipeline: thin operators, panels and properties.

Workers are imported lazily inside ``execute`` so that enabling the add-on stays cheap and
a broken optional dependency cannot stop the rest of the add-on from loading.
"""

import importlib

_MODULES = ("ops_acclaim", "ops_capture", "ops_cameras", "ops_actor", "ops_export", "ops_footage", "panel")


def _modules():
    return [importlib.import_module(f".{name}", __package__) for name in _MODULES]


def register():
    for module in _modules():
        module.register()


def unregister():
    for module in reversed(_modules()):
        module.unregister()
