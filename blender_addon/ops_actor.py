"""Actor building from the Mocap panel, and File > Import > Point Cloud.

"Build Actor" turns the selected mesh or point-cloud object into a rigged, skinned actor:
the object is written to a temporary file (world coordinates) and
``python -m pipeline actor build`` runs with the pipeline's interpreter (the fitter needs
SciPy, which Blender's Python lacks; bone heat and actor.blend run in further Blender
children there, so a crash cannot take the user's Blender down). It runs as Capture does
(``child_jobs``): its stages in the status bar, Esc stops it and its Blender children, and
the actor folder is written only when complete. The new armature, its skinned mesh and the
bind action are then appended from ACTOR_DIR/actor.blend into the scene.

"Fit Actor to Take" runs ``actor fit`` the same way on the selected actor's armature (its
``actor_dir``) and a take captured with a model of it, and adds the fitted actor.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ._core import expected_errors, pipeline_module
from .child_jobs import PipelineJobOperator

_AXES = [("AUTO", "Detect", "Detect from the body's shape")] + [
    (a, a, f"{a} axis") for a in ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
]


def object_geometry(obj):
    """World-space vertices (n, 3) and triangles (m, 3) of a mesh object."""
    mesh = obj.data
    co = np.empty(3 * len(mesh.vertices))
    mesh.vertices.foreach_get("co", co)
    m = np.array(obj.matrix_world)
    vertices = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    mesh.calc_loop_triangles()
    tris = np.empty(3 * len(mesh.loop_triangles), dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return vertices, tris.reshape(-1, 3)


def default_template_asf() -> Path:
    """The template skeleton shipped with the add-on (the repository's, in a checkout)."""
    from .child_process import package_root

    return package_root() / "assets" / "cmu" / "02.asf"


def build_command(python, geometry_path, is_scan, asf, out, weights, up, front, overwrite=False) -> list[str]:
    cmd = [
        python,
        "-m",
        "pipeline",
        "actor",
        "build",
        "--points" if is_scan else "--mesh",
        str(geometry_path),
        "--asf",
        str(asf),
        "--out",
        str(out),
        "--weights",
        weights,
    ]
    if up != "AUTO":
        cmd += ["--up", up]
    if front != "AUTO":
        cmd += ["--front", front]
    if overwrite:
        cmd.append("--overwrite")
    return cmd


def append_actor(context, blend_path):
    """Append the armature and mesh objects of an actor.blend into the active collection."""
    with bpy.data.libraries.load(str(blend_path), link=False) as (source, target):
        target.objects = list(source.objects)
    collection = context.collection or context.scene.collection
    objects = [obj for obj in target.objects if obj is not None]
    for obj in objects:
        collection.objects.link(obj)
    rig = next((o for o in objects if o.type == "ARMATURE"), None)
    return rig, [o for o in objects if o.type == "MESH"]


def checked_actor_folder(operator, directory, verb: str, label: str):
    """The folder ``directory`` (a Blender path) as an absolute Path, if ``verb`` (one of
    ``pipeline.core.outputs``' verbs) may write its actor there; otherwise None, said through
    ``operator.report`` in the panel's words (``label``, *Overwrite*)."""
    errors = pipeline_module("core.errors")
    outputs = pipeline_module("core.outputs")
    out = Path(bpy.path.abspath(directory)).resolve()
    if out.name == "":
        operator.report({"ERROR"}, f"the {label.lower()} needs a name")
        return None
    try:
        outputs.check_output_dir(out, verb, operator.overwrite, label, "tick Overwrite")
    except errors.PipelineError as exc:
        operator.report({"ERROR"}, str(exc))
        return None
    return out


def add_built_actor(operator, context, out, hide=()):
    """Append ACTOR_DIR ``out``'s actor.blend, mark its armature with the folder, hide the
    objects ``hide`` and make the armature the active, only selected object; the armature,
    or None (said through ``operator.report``) when the .blend holds none."""
    rig, meshes = append_actor(context, out / "actor.blend")
    if rig is None:
        operator.report({"ERROR"}, f"{out / 'actor.blend'} holds no armature")
        return None, meshes
    rig["actor_dir"] = str(out)
    for obj in hide:
        obj.hide_set(True)
    for other in context.view_layer.objects.selected:
        other.select_set(False)
    rig.select_set(True)
    context.view_layer.objects.active = rig
    return rig, meshes


class MOCAP_OT_build_actor(PipelineJobOperator, bpy.types.Operator):
    """Fit the template skeleton inside the selected mesh or point cloud, skin it, and add the rigged actor"""

    bl_idname = "mocap.build_actor"
    bl_label = "Build Actor"
    bl_options = {"REGISTER", "UNDO"}
    job_label = "Build Actor"

    asf_path: StringProperty(
        name="Template ASF",
        subtype="FILE_PATH",
        description="CMU-style skeleton whose hierarchy and DOFs to keep; empty: the bundled CMU subject 02",
    )
    directory: StringProperty(
        name="Actor Folder", subtype="DIR_PATH", description="ACTOR_DIR to write: a new or empty folder"
    )
    overwrite: BoolProperty(
        name="Overwrite",
        default=False,
        description="Replace an actor that Build Actor made in this folder before (never a folder of anything else)",
    )
    weight_method: EnumProperty(
        name="Weights",
        default="ENVELOPE",
        items=[
            ("ENVELOPE", "Envelope", "Capsule envelopes per bone with a smooth fall-off"),
            ("HEAT", "Bone Heat", "Blender's automatic weights, envelope where they fail"),
        ],
    )
    up_axis: EnumProperty(name="Up", items=_AXES, default="AUTO")
    front_axis: EnumProperty(name="Front", items=_AXES, default="AUTO")
    hide_source: BoolProperty(
        name="Hide Source", default=True, description="Hide the scanned object once the actor is added"
    )

    _tmp = None

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "MESH"

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        errors = pipeline_module("core.errors")
        outputs = pipeline_module("core.outputs")
        pointcloud = pipeline_module("scan.pointcloud")
        from .ops_capture import pipeline_python

        obj = context.active_object
        if not self.directory:
            self.report({"ERROR"}, "set the actor folder")
            return {"CANCELLED"}
        asf = bpy.path.abspath(self.asf_path) if self.asf_path else str(default_template_asf())
        # the CLI checks again; this refuses before the geometry is even written out
        out = checked_actor_folder(self, self.directory, outputs.VERB_ACTOR_BUILD, "Actor Folder")
        if out is None:
            return {"CANCELLED"}
        vertices, faces = object_geometry(obj)
        is_scan = len(faces) == 0
        self.report({"INFO"}, f"Building actor from {obj.name} ({len(vertices)} {'points' if is_scan else 'vertices'})")
        # the geometry file lives as long as the job, which may outlast this call (modal)
        self._tmp = tempfile.TemporaryDirectory(prefix="mocap-actor-")
        path = Path(self._tmp.name) / ("scan.ply" if is_scan else "mesh.obj")
        try:
            if is_scan:
                pointcloud.write_ply(path, vertices)
            else:
                pointcloud.write_obj(path, vertices, faces)
        except (errors.PipelineError, OSError) as exc:
            self.job_ended(context)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self._source = obj.name
        self._out = out
        command = build_command(
            pipeline_python(context),
            path,
            is_scan,
            asf,
            out,
            self.weight_method.lower(),
            self.up_axis,
            self.front_axis,
            self.overwrite,
        )
        return self.run_job(context, command)

    def job_ended(self, context):
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def job_finished(self, context, job):
        out = self._out
        if job.returncode != 0:
            self.report({"ERROR"}, f"Build Actor failed: {job.error_message()}")
            return {"CANCELLED"}
        for line in job.lines:
            if line.startswith(("actor:", "joints:", "bind pose:", "weights:")):
                level = "WARNING" if "fallback" in line else "INFO"
                self.report({level}, line)
        source = bpy.data.objects.get(self._source)
        rig, meshes = add_built_actor(self, context, out, [source] if self.hide_source and source is not None else [])
        if rig is None:
            return {"CANCELLED"}
        context.scene.frame_set(1)
        self.report(
            {"INFO"},
            f"Actor {rig.name} added ({len(meshes[0].vertex_groups) if meshes else 0} vertex groups) from {out}",
        )
        return {"FINISHED"}


def fit_command(
    python, actor_dir, take, calibration, out, passes=2, overwrite=False, refine_cameras=False
) -> list[str]:
    cmd = [python, "-m", "pipeline", "actor", "fit", str(actor_dir), "--take", str(take), "--cameras", str(calibration)]
    cmd += ["--out", str(out), "--passes", str(int(passes))]
    if refine_cameras:
        cmd.append("--refine-cameras")
    if overwrite:
        cmd.append("--overwrite")
    return cmd


class MOCAP_OT_fit_actor(PipelineJobOperator, bpy.types.Operator):
    """Reshape the selected actor to the performer of a take captured with it (a T-pose) and add the fitted actor"""

    bl_idname = "mocap.fit_actor"
    bl_label = "Fit Actor to Take"
    bl_options = {"REGISTER", "UNDO"}
    job_label = "Fit Actor"

    take_dir: StringProperty(
        name="Take Folder",
        subtype="DIR_PATH",
        description="A take that Capture wrote with a model of this actor, e.g. the performer standing in a T-pose",
    )
    calibration: StringProperty(
        name="Calibration", subtype="FILE_PATH", description="The calibration the take was captured in"
    )
    directory: StringProperty(
        name="Fitted Actor Folder", subtype="DIR_PATH", description="ACTOR_DIR to write: a new or empty folder"
    )
    passes: IntProperty(
        name="Passes",
        default=2,
        min=0,
        max=10,
        description="Passes of refining the take's poses on the reshaped actor, each followed by a shape fit",
    )
    refine_cameras: BoolProperty(
        name="Correct Cameras",
        default=False,
        description="Also correct each camera's pose a little with the shape and write the corrected calibration "
        "as calibration.toml in the fitted actor's folder: render, train and capture in it",
    )
    overwrite: BoolProperty(
        name="Overwrite",
        default=False,
        description="Replace an actor that Fit Actor made in this folder before (never a folder of anything else)",
    )
    hide_source: BoolProperty(name="Hide Source", default=True, description="Hide the actor it was fitted from")

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and bool(obj.get("actor_dir"))

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        outputs = pipeline_module("core.outputs")
        from .ops_capture import pipeline_python

        if not (self.take_dir and self.calibration and self.directory):
            self.report({"ERROR"}, "set the take folder, the calibration and the fitted actor folder")
            return {"CANCELLED"}
        # the CLI checks again; this refuses before a child is started
        out = checked_actor_folder(self, self.directory, outputs.VERB_ACTOR_FIT, "Fitted Actor Folder")
        if out is None:
            return {"CANCELLED"}
        self._source = context.active_object.name
        self._out = out
        command = fit_command(
            pipeline_python(context),
            bpy.path.abspath(context.active_object["actor_dir"]),
            bpy.path.abspath(self.take_dir),
            bpy.path.abspath(self.calibration),
            out,
            self.passes,
            self.overwrite,
            self.refine_cameras,
        )
        return self.run_job(context, command)

    def job_finished(self, context, job):
        out = self._out
        if job.returncode != 0:
            self.report({"ERROR"}, f"Fit Actor failed: {job.error_message()}")
            return {"CANCELLED"}
        for line in job.lines:
            if line.startswith(("lengths ", "cameras corrected")):
                self.report({"INFO"}, line)
        source = bpy.data.objects.get(self._source)
        hide = [source, *source.children] if self.hide_source and source is not None else []
        rig, _ = add_built_actor(self, context, out, hide)
        if rig is None:
            return {"CANCELLED"}
        self.report({"INFO"}, f"Fitted actor {rig.name} added from {out}")
        return {"FINISHED"}


class IMPORT_MESH_OT_point_cloud(bpy.types.Operator, ImportHelper):
    """Import a point cloud (PLY, XYZ) as a vertex-only mesh object"""

    bl_idname = "import_mesh.point_cloud"
    bl_label = "Import Point Cloud"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".ply"
    filter_glob: StringProperty(default="*.ply;*.xyz;*.xyzn;*.txt;*.pts;*.asc", options={"HIDDEN"})
    up_axis: EnumProperty(
        name="File Up",
        default="+Z",
        items=[
            ("+Z", "+Z", "The file is Z-up like Blender: coordinates are kept"),
            ("+Y", "+Y", "The file is Y-up (like OBJ and ASF): (x, y, z) → (x, −z, y)"),
        ],
    )

    def execute(self, context):
        pointcloud = pipeline_module("scan.pointcloud")
        try:
            cloud = pointcloud.read_point_cloud(self.filepath)
        except expected_errors() as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        points = cloud.points
        if self.up_axis == "+Y":
            points = points @ pipeline_module("motion.armature_pose").ASF_TO_BLENDER.T
        from .actor_blender import mesh_object

        obj = mesh_object(
            Path(self.filepath).stem, points, np.zeros((0, 3), int), context.collection or context.scene.collection
        )
        for other in context.view_layer.objects.selected:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        self.report({"INFO"}, f"Imported {len(points)} points as {obj.name}")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(IMPORT_MESH_OT_point_cloud.bl_idname, text="Point Cloud (.ply/.xyz)")


classes = (MOCAP_OT_build_actor, MOCAP_OT_fit_actor, IMPORT_MESH_OT_point_cloud)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    _unregister_classes()
