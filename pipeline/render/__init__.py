"""Rendering the training views: a numpy/OpenCV rasteriser, the bpy renderer (the only
module that runs inside Blender, imported only where bpy exists), the batch renderer of
a DATASET directory and its reader.

Takes an actor, poses and cameras; gives a DATASET of silhouettes (and colour images).
"""

from .dataset import Dataset, open_dataset
from .raster import RasterRenderer
from .render_dataset import render_dataset

__all__ = ["Dataset", "RasterRenderer", "open_dataset", "render_dataset"]
