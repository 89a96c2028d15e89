"""Pure core of the markerless motion-capture pipeline.

Nothing here imports bpy at module level; the one module that must run inside bpy
(``pipeline.render.render_bpy``) is imported only where bpy exists.
"""

__version__ = "0.1.0"
