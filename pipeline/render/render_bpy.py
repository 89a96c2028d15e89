"""Silhouettes rendered by Blender's Workbench engine, with the real lens distortion.

The one pipeline module that needs bpy; it imports bpy only inside its functions, so
``import pipeline.render.render_bpy`` is cheap and safe anywhere, and the renderer itself runs
wherever bpy does (the ``bpy`` wheel or Blender).

Blender cameras are pinholes, so each view is rendered undistorted and warped into the
distorted image with ``cv2.remap``. The undistorted coordinates of every real pixel are
computed once per camera; the warp maps are an affine function of them. Resampling a
binary image moves its edges by up to half a sample, which alone costs several percent
of IoU on a small silhouette, so the pinhole of each render is not the calibrated K but
the one whose pixel centres best coincide with the real pixel centres that it is sampled
at (a least-squares fit over the pixels that the mesh can cover, ``oversample`` × finer,
odd so that centres stay centres). Over a person-sized region the distortion is nearly
affine and the samples then sit within a few hundredths of a pixel of the right place;
the render also covers only that region (plus a margin), which is much cheaper than the
whole frame. Where the lens bends too much for that (a wide lens, a big silhouette), the
render is made ``oversample`` times finer instead: nearest-sample resampling of a binary
image at spacing h misplaces an edge by about h/4 on average.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import tempfile
import weakref

import cv2
import numpy as np

from ..cameras import Camera, blender_camera_parameters, blender_matrix_world
from ..core import PipelineError
from .raster import check_backgrounds, check_mesh, face_colours, shade_faces

CLIP_START = 0.01
CLIP_END = 1000.0
MAX_OVERSAMPLE = 9
EDGE_TOLERANCE = 0.04  # pixels of mean silhouette-edge error that "auto" accepts
SHADE_ATTRIBUTE = "mocap_shade"


# --- Blender cameras that project like calibrated pinholes --------------------------------


def configure_camera_data(cam_data, camera: Camera):
    """Set a ``bpy.types.Camera`` so that, at ``camera``'s resolution and pixel aspect, it
    projects exactly like ``camera``'s pinhole K (distortion is not representable)."""
    params = blender_camera_parameters(camera.K, camera.size)
    cam_data.type = "PERSP"
    cam_data.lens_unit = "MILLIMETERS"
    cam_data.sensor_fit = params.sensor_fit
    cam_data.sensor_width = params.sensor_width
    cam_data.sensor_height = params.sensor_height
    cam_data.lens = params.lens
    cam_data.shift_x = params.shift_x
    cam_data.shift_y = params.shift_y
    cam_data.clip_start = CLIP_START
    cam_data.clip_end = CLIP_END
    return params


def configure_camera_object(obj, camera: Camera):
    """Camera data and matrix_world of ``obj`` from ``camera``; returns the parameters."""
    # deferred: bpy exists only inside Blender or where the bpy module is installed
    import mathutils

    params = configure_camera_data(obj.data, camera)
    obj.matrix_world = mathutils.Matrix(blender_matrix_world(camera.R, camera.t).tolist())
    return params


def apply_render_settings(scene, params):
    """Scene resolution and pixel aspect for a camera (Blender keeps these per scene)."""
    render = scene.render
    render.resolution_x = params.resolution_x
    render.resolution_y = params.resolution_y
    render.resolution_percentage = 100
    render.pixel_aspect_x = params.pixel_aspect_x
    render.pixel_aspect_y = params.pixel_aspect_y


# --- the renderer ---------------------------------------------------------------------------


@contextlib.contextmanager
def _quiet_stdout(enabled=True):
    """Silence Blender's C-level "Saved: ..." lines for the duration of a render."""
    if not enabled:
        yield
        return
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable file descriptor 1 (e.g. a GUI session on Windows)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _remove_datablocks(names):
    # deferred: bpy exists only inside Blender or where the bpy module is installed
    import bpy

    for collection, name in names:
        block = getattr(bpy.data, collection).get(name)
        if block is not None:
            getattr(bpy.data, collection).remove(block)


def _bounding_box(camera: Camera, vertices, margin: int = 2):
    """Pixel box (u0, v0, u1, v1), inclusive, that holds the mesh in ``camera``, or None."""
    p = camera.to_camera(vertices)
    if np.any(p[:, 2] <= 0):
        # Part of the mesh is beside or behind the camera: its projection is unbounded.
        return 0, 0, camera.width - 1, camera.height - 1
    uv = camera.project_camera_points(p)
    lo = np.floor(uv.min(axis=0)).astype(int) - margin
    hi = np.ceil(uv.max(axis=0)).astype(int) + margin
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [camera.width - 1, camera.height - 1])
    if np.any(hi < lo):
        return None
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def fit_view(camera: Camera, xy, box, oversample: int = 1):
    """The pinhole whose pixel centres best coincide with ``camera``'s over ``box``.

    ``xy`` holds the undistorted normalised coordinates of every pixel of ``camera``
    (H, W, 2). Returns (virtual camera, map_x, map_y) where the maps give, for each pixel
    of the box, where to sample the virtual render.
    """
    if oversample < 1 or oversample % 2 == 0:
        raise PipelineError(f"oversample must be an odd positive integer, got {oversample}")
    u0, v0, u1, v1 = box
    k = oversample
    pad = 2 * k  # virtual pixels of margin around the box
    sub = xy[v0 : v1 + 1, u0 : u1 + 1]
    fit = []
    for axis, start in ((0, u0), (1, v0)):
        coord = sub[..., axis].ravel()
        pixel = np.indices(sub.shape[:2])[1 - axis].ravel()
        # Real pixel i of the box should land on the centre of virtual pixel k·i + (k-1)/2.
        target = k * pixel + (k - 1) / 2 + pad
        if np.ptp(coord) > 0:
            slope, intercept = np.polyfit(coord, target, 1)
        else:  # a one-pixel-wide box: keep the calibrated scale
            slope = k * camera.K[axis, axis]
            intercept = target[0] - slope * coord[0]
        fit.append((slope, intercept))
    (fx, cx), (fy, cy) = fit
    map_x = fx * sub[..., 0] + cx
    map_y = fy * sub[..., 1] + cy
    # Grow the virtual image until every sample lands inside it (the fit is not exact).
    shift_x = max(0, int(np.ceil(-0.5 - map_x.min())) + 1)
    shift_y = max(0, int(np.ceil(-0.5 - map_y.min())) + 1)
    map_x += shift_x
    map_y += shift_y
    width = int(np.ceil(map_x.max() + 0.5)) + 1
    height = int(np.ceil(map_y.max() + 0.5)) + 1
    K = np.array([[fx, 0.0, cx + shift_x], [0.0, fy, cy + shift_y], [0.0, 0.0, 1.0]])
    virtual = Camera(camera.name, (width, height), K, np.zeros(0), camera.R, camera.t)
    return virtual, map_x.astype(np.float32), map_y.astype(np.float32)


def misalignment(map_x, map_y, oversample: int = 1) -> float:
    """Mean distance, in real pixels, from each sample to its virtual pixel centre."""
    off = np.abs(map_x - np.rint(map_x)) + np.abs(map_y - np.rint(map_y))
    return float(off.mean()) / (2 * oversample)


def choose_oversample(misaligned: float, tolerance: float, most: int = MAX_OVERSAMPLE) -> int:
    """1 when the fitted samples are already close enough, else the odd factor whose
    sampling error (about 1/(4k) pixel) meets ``tolerance``, at most ``most``."""
    if misaligned <= tolerance:
        return 1
    k = int(np.ceil(0.25 / tolerance))
    k += 1 - k % 2
    return int(min(k, most - 1 + most % 2))


class BpyRenderer:
    """Workbench silhouettes of a mesh in every camera, at ``scale`` × the calibrated size.

    Same API as :class:`pipeline.render.raster.RasterRenderer`: ``render(vertices, faces)``
    returns one (H, W) uint8 mask (0/255) per camera. It owns a private scene in
    ``bpy.data`` (the user's scenes are untouched) and a temporary directory; use it as a
    context manager or call :meth:`close`. ``oversample`` is an odd integer, or "auto" to
    render finer only when the lens bends the view more than ``edge_tolerance`` pixels.
    ``crop=False`` renders the undistorted cover of the whole frame instead of the region
    the mesh can reach (slower, and the single fitted pinhole is then further off).
    """

    def __init__(
        self,
        cameras,
        scale: float = 1.0,
        oversample="auto",
        edge_tolerance: float = EDGE_TOLERANCE,
        crop: bool = True,
        quiet: bool = True,
    ):
        # deferred: bpy exists only inside Blender or where the bpy module is installed
        import bpy

        cameras = list(cameras)
        if not cameras:
            raise PipelineError("no cameras to render with")
        if oversample != "auto" and (not isinstance(oversample, int) or oversample < 1 or oversample % 2 == 0):
            raise PipelineError(f'oversample must be "auto" or an odd positive integer, got {oversample!r}')
        if not edge_tolerance > 0:
            raise PipelineError("edge_tolerance must be positive")
        self.scale = scale
        self.oversample = oversample
        self.edge_tolerance = edge_tolerance
        self.crop = crop
        self.last_oversample = [None] * len(cameras)
        self.quiet = quiet
        self.cameras = [c.scaled(scale) for c in cameras]
        # The one expensive use of the distortion model, done once per camera.
        self._undistorted = [c.undistort_pixels(c.pixel_grid()) for c in self.cameras]
        self._tmp = tempfile.mkdtemp(prefix="mocap_bpy_render_")
        self._owned = []
        self._faces = None
        self._vertices = None
        self._finalizer = weakref.finalize(self, BpyRenderer._cleanup, self._owned, self._tmp)

        tag = os.path.basename(self._tmp)
        self.scene = bpy.data.scenes.new(f"mocap_silhouettes_{tag}")
        self._owned.append(("scenes", self.scene.name))
        self._setup_scene(self.scene)
        self.mesh = bpy.data.meshes.new(f"mocap_silhouette_mesh_{tag}")
        self._owned.append(("meshes", self.mesh.name))
        self.mesh_object = bpy.data.objects.new(self.mesh.name, self.mesh)
        self._owned.insert(0, ("objects", self.mesh_object.name))
        self.scene.collection.objects.link(self.mesh_object)

        self._views = []
        for i, cam in enumerate(self.cameras):
            data = bpy.data.cameras.new(f"mocap_view_{tag}_{i}")
            obj = bpy.data.objects.new(data.name, data)
            self._owned.insert(0, ("objects", obj.name))
            self._owned.append(("cameras", data.name))
            self.scene.collection.objects.link(obj)
            configure_camera_object(obj, cam)
            self._views.append((obj, os.path.join(self._tmp, f"view{i}.png")))

    @staticmethod
    def _setup_scene(scene):
        scene.render.engine = "BLENDER_WORKBENCH"
        shading = scene.display.shading
        shading.light = "FLAT"
        shading.color_type = "SINGLE"
        shading.single_color = (1.0, 1.0, 1.0)
        shading.show_cavity = False
        shading.show_shadows = False
        shading.show_specular_highlight = False
        shading.show_xray = False
        scene.display.render_aa = "OFF"
        scene.render.film_transparent = True
        scene.render.dither_intensity = 0.0
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.view_settings.view_transform = "Standard"
        settings = scene.render.image_settings
        settings.file_format = "PNG"
        settings.color_mode = "RGBA"
        settings.color_depth = "8"
        settings.compression = 0

    # --- public API ---------------------------------------------------------------------

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self._finalizer()

    @staticmethod
    def _cleanup(owned, tmp):
        with contextlib.suppress(Exception):
            _remove_datablocks(owned)
        shutil.rmtree(tmp, ignore_errors=True)

    @property
    def sizes(self):
        return [c.size for c in self.cameras]

    def render(self, vertices, faces) -> list[np.ndarray]:
        self.set_mesh(vertices, faces)
        return [self._render_view(i) for i in range(len(self._views))]

    def render_camera(self, index: int, vertices, faces) -> np.ndarray:
        self.set_mesh(vertices, faces)
        return self._render_view(index)

    def render_rgb(self, vertices, faces, backgrounds=None, vertex_colours=None):
        """(masks, images) like :meth:`pipeline.render.raster.RasterRenderer.render_rgb`.

        Each triangle's Lambert shade for the camera (:func:`pipeline.render.raster.shade_faces`)
        is written to a per-corner colour attribute that Workbench draws unlit (FLAT
        light, vertex colours): Blender does the visibility, the lens warp is the masks'
        one, and the colour frame is composited over the background through the mask.
        """
        self.set_mesh(vertices, faces)
        backgrounds = check_backgrounds(backgrounds, self.cameras)
        base = face_colours(self._faces, vertex_colours, len(self._vertices))
        attribute = self._shade_attribute()
        corners = np.ones((len(self._faces), 3, 4), np.float32)
        shading = self.scene.display.shading
        shading.color_type = "VERTEX"
        masks, images = [], []
        try:
            for index, background in enumerate(backgrounds):
                shade = shade_faces(self._vertices, self._faces, self.cameras[index], base)
                corners[..., :3] = shade[:, None, :] / np.float32(255)
                attribute.data.foreach_set("color_srgb", corners.ravel())
                self.mesh.update()
                mask, colour = self._render_view(index, colour=True)
                image = background.copy()
                inside = mask > 0
                image[inside] = colour[inside]
                masks.append(mask)
                images.append(image)
        finally:
            shading.color_type = "SINGLE"
        return masks, images

    def _shade_attribute(self):
        colours = self.mesh.color_attributes
        attribute = colours.get(SHADE_ATTRIBUTE)
        if attribute is None:
            # Bytes in sRGB, like the 8-bit frames: the shade survives the round trip
            # through Workbench's linear colour and the Standard view transform.
            attribute = colours.new(SHADE_ATTRIBUTE, "BYTE_COLOR", "CORNER")
        colours.active_color = attribute
        colours.render_color_index = colours.active_color_index
        return attribute

    def set_mesh(self, vertices, faces):
        """Load the mesh; only vertex positions are written when the faces are unchanged."""
        if not self._finalizer.alive:
            raise PipelineError("renderer is closed")
        vertices, faces = check_mesh(vertices, faces)
        mesh = self.mesh
        if self._faces is None or not np.array_equal(self._faces, faces) or len(mesh.vertices) != len(vertices):
            self._build_topology(vertices, faces)
        mesh.vertices.foreach_set("co", vertices.astype(np.float32).ravel())
        mesh.update()
        self._vertices = vertices

    def _build_topology(self, vertices, faces):
        mesh = self.mesh
        mesh.clear_geometry()
        mesh.vertices.add(len(vertices))
        mesh.loops.add(faces.size)
        mesh.polygons.add(len(faces))
        mesh.loops.foreach_set("vertex_index", faces.astype(np.int32).ravel())
        mesh.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
        mesh.update()
        self._faces = faces.copy()

    def _render_view(self, index: int, colour: bool = False):
        """The mask of one camera; with ``colour`` also the (H, W, 3) RGB render, warped
        the same way (zero where the mask is)."""
        # deferred: bpy exists only inside Blender or where the bpy module is installed
        import bpy

        camera = self.cameras[index]
        mask = np.zeros((camera.height, camera.width), np.uint8)
        rgb = np.zeros((camera.height, camera.width, 3), np.uint8) if colour else None
        box = _bounding_box(camera, self._vertices)
        if box is None:
            return (mask, rgb) if colour else mask
        if not self.crop:
            box = (0, 0, camera.width - 1, camera.height - 1)
        xy = self._undistorted[index]
        k = 1 if self.oversample == "auto" else self.oversample
        virtual, map_x, map_y = fit_view(camera, xy, box, k)
        if self.oversample == "auto":
            k = choose_oversample(misalignment(map_x, map_y), self.edge_tolerance)
            if k > 1:
                virtual, map_x, map_y = fit_view(camera, xy, box, k)
        self.last_oversample[index] = k
        obj, path = self._views[index]
        params = configure_camera_data(obj.data, virtual)
        scene = self.scene
        scene.camera = obj
        apply_render_settings(scene, params)
        scene.render.filepath = path
        with _quiet_stdout(self.quiet):
            bpy.ops.render.render(write_still=True, scene=scene.name)
        image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if image is None or image.ndim != 3 or image.shape[2] != 4:
            raise PipelineError(f"Blender did not write an RGBA image to {path}")
        alpha = image[..., 3]
        # Nearest: each real pixel takes the one virtual sample fitted onto its centre.
        warped = cv2.remap(alpha, map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        u0, v0, u1, v1 = box
        mask[v0 : v1 + 1, u0 : u1 + 1] = np.where(warped >= 128, 255, 0)
        if not colour:
            return mask
        bgr = cv2.remap(
            np.ascontiguousarray(image[..., :3]),
            map_x,
            map_y,
            cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        rgb[v0 : v1 + 1, u0 : u1 + 1] = bgr[..., ::-1]
        return mask, rgb
