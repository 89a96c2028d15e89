"""Capture from the Mocap panel: run the external pipeline, then apply the take.

"Capture" starts ``python -m pipeline capture …`` in a child process (:mod:`.child_process`:
Blender's own Python with the extension's wheels, a checkout's ``.venv``, or the interpreter
set in the add-on preferences), follows its progress lines without blocking the UI, can be
cancelled with Esc (``child_jobs``), and finally keys the result on the armature. In
background mode (``blender --background``) the same operator simply waits.
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ._core import pipeline_module
from .child_jobs import PipelineJobOperator
from .child_process import default_python


def _addon_name() -> str:
    return __package__.rpartition(".")[0] or __package__


class MocapPreferences(bpy.types.AddonPreferences):
    bl_idname = _addon_name()

    python_path: StringProperty(
        name="Pipeline Python",
        subtype="FILE_PATH",
        default="",
        description="Interpreter with numpy, scipy, scikit-learn and OpenCV that runs the "
        "capture pipeline; empty: Blender's own Python with the extension's wheels (from a "
        "repository checkout: its .venv)",
    )

    def draw(self, context):
        self.layout.prop(self, "python_path")
        self.layout.label(text=f"Default: {default_python()}")


def pipeline_python(context) -> str:
    addon = context.preferences.addons.get(_addon_name())
    path = getattr(addon.preferences, "python_path", "") if addon else ""
    return bpy.path.abspath(path) if path else default_python()


def capture_command(
    python,
    model,
    cameras,
    input_kind,
    input_path,
    out,
    background="",
    smooth=1.0,
    fps=0.0,
    blend="",
    refine=False,
    refine_passes=3,
    refine_search=True,
    segmentation="BACKGROUND",
    overwrite=False,
    background_frames=0,
    carve=False,
) -> list[str]:
    """The pipeline's capture command line for the dialog's settings. Colour footage needs a
    background: the clean plates folder, (``background_frames`` N > 0) the first N frames
    learnt as background, or (segmentation "TAKE") one learnt from the whole take; a person
    segmenter needs none. ``carve`` cuts every view to what the cameras agree on."""
    errors = pipeline_module("core.errors")
    if background and background_frames > 0 and segmentation == "BACKGROUND":
        raise errors.PipelineError(
            "give either a Clean Plates folder or Background Frames (the background learnt "
            "from the first frames), not both"
        )
    if segmentation == "TAKE" and (background or background_frames > 0):
        raise errors.PipelineError(
            "Segmentation 'Learn from the Take' needs no Clean Plates folder and no Background "
            "Frames: clear them, or choose 'Clean Plates'"
        )
    cmd = [python, "-m", "pipeline", "capture", model, "--cameras", cameras]
    source = Path(input_path)
    if input_kind == "VIDEOS":
        videos = sorted(p for p in source.iterdir() if p.is_file()) if source.is_dir() else []
        if not videos:
            raise errors.PipelineError(f"{source}: expected a folder with one video per camera, named <camera>.<ext>")
        cmd.append("--videos")
        cmd += [f"{p.stem}={p}" for p in videos]
    else:
        cmd += ["--frames" if input_kind == "FRAMES" else "--masks", str(source)]
    if segmentation == "PERSON" and input_kind != "MASKS":
        cmd += ["--segmentation", "person"]
    elif segmentation == "TAKE" and input_kind != "MASKS":
        cmd.append("--background-take")
    elif background:
        cmd += ["--background", background]
    elif background_frames > 0 and input_kind != "MASKS":
        cmd += ["--background-frames", str(int(background_frames))]
    if carve and input_kind != "MASKS":
        cmd.append("--carve")
    cmd += ["--out", out, "--smooth", str(smooth)]
    if overwrite:
        cmd.append("--overwrite")
    if fps and fps > 0:  # 0: the videos' own rate (image folders: the pipeline's default)
        cmd += ["--fps", str(fps)]
    if blend:
        cmd += ["--blend", blend]
    if refine:
        cmd += ["--refine", "--refine-passes", str(int(refine_passes))]
        if not refine_search:
            cmd.append("--no-refine-search")
    return cmd


def take_fps(take_dir) -> float | None:
    """The frame rate a capture used, from its quality.json (None if it does not say)."""
    try:
        return float(json.loads((Path(take_dir) / "quality.json").read_text())["footage"]["fps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def driven_skeleton(obj, skeleton):
    """The skeleton armature ``obj`` was built from, if a take of ``skeleton`` can be keyed
    on it; otherwise an error that says why in the panel's words (not the add-on's)."""
    from . import acclaim_blender

    errors = pipeline_module("core.errors")
    choices = "select the actor's armature, or make no armature active to get a new one"
    if not obj.data.get(acclaim_blender.ASF_TEXT_PROP):
        missing = [n for n in skeleton.bones if n not in obj.data.bones]
        why = f"no bone {missing[0]!r} of the take's skeleton" if missing else "it keeps no ASF skeleton"
        raise errors.PipelineError(
            f"The armature {obj.name!r} was not built from an ASF skeleton by this add-on ({why}); "
            "build the actor with Build Actor or import the ASF first (File > Import > Acclaim), "
            "or make no armature active to get a new one"
        )
    stored = acclaim_blender.stored_skeleton(obj)
    missing = [n for n in skeleton.bones if n not in stored.bones]
    if missing:
        raise errors.PipelineError(
            f"The armature {obj.name!r} has another skeleton than the take's (no bone {missing[0]!r}, "
            f"{len(missing)} of the take's {len(skeleton.bones)} bones missing); {choices}"
        )
    return stored


def apply_take(context, filepath, fps=None):
    """Key a captured take (``capture.amc`` with ``actor.asf`` beside it) on the active
    armature, which must carry the take's skeleton (:func:`driven_skeleton`), or on a new
    armature when no armature is active."""
    acclaim = pipeline_module("motion.acclaim")
    kinematics = pipeline_module("motion.kinematics")
    errors = pipeline_module("core.errors")
    from . import acclaim_blender

    amc = Path(filepath)
    asf = amc.with_name("actor.asf")
    if not asf.is_file():
        found = acclaim.find_asf_for_amc(amc)
        if found is None:
            raise errors.FileFormatError(amc, "no actor.asf beside the take")
        asf = found
    skeleton = acclaim.read_asf(asf)
    motion = acclaim.read_amc(amc, skeleton)
    obj = context.active_object
    target = None
    if obj is not None and obj.type == "ARMATURE":
        target = driven_skeleton(obj, skeleton)
    if target is None:
        obj = acclaim_blender.build_armature(skeleton, name=amc.parent.name or "take", context=context)
        target = skeleton
    else:
        motion = kinematics.retarget(skeleton, motion, target)
    previous = obj.animation_data.action if obj.animation_data else None
    if previous is not None:
        # Keep earlier takes (and the actor's bind pose) when the rig gets a new one.
        previous.use_fake_user = True
    action = acclaim_blender.apply_motion(
        obj, target, motion, fps=fps, action_name=amc.parent.name or amc.stem, scene=context.scene
    )
    action.use_fake_user = True
    # where the take came from: Show Footage finds its footage and masks there
    action["mocap_take"] = str(amc.parent)
    return obj, action


class MOCAP_OT_apply_take(bpy.types.Operator):
    """Load a captured take (capture.amc) onto the active armature"""

    bl_idname = "mocap.apply_take"
    bl_label = "Apply Take"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(subtype="FILE_PATH")
    filter_glob: StringProperty(default="*.amc", options={"HIDDEN"})

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        errors = pipeline_module("core.errors")
        try:
            obj, action = apply_take(context, self.filepath)
        except (errors.PipelineError, OSError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Applied {action.name} to {obj.name}")
        return {"FINISHED"}


class MOCAP_OT_capture(PipelineJobOperator, bpy.types.Operator):
    """Capture motion from calibrated footage with a trained actor model"""

    bl_idname = "mocap.capture"
    bl_label = "Capture"
    job_label = "Capture"

    model: StringProperty(name="Model", subtype="DIR_PATH", description="Trained MODEL folder")
    cameras: StringProperty(
        name="Calibration",
        subtype="FILE_PATH",
        description="Calib.toml, EasyMocap folder, Qualisys .qca.txt or calibration JSON",
    )
    input_kind: EnumProperty(
        name="Input",
        items=[
            ("FRAMES", "Image Folders", "DIR/<camera>/<frame>.png|jpg"),
            ("VIDEOS", "Videos", "a folder with one video per camera, named <camera>.<ext>"),
            ("MASKS", "Silhouette Masks", "DIR/<camera>/<frame>.png, white = person"),
        ],
        default="FRAMES",
    )
    input_path: StringProperty(name="Footage", subtype="DIR_PATH")
    background: StringProperty(
        name="Clean Plates", subtype="DIR_PATH", description="Optional folder with <camera>.png background plates"
    )
    background_frames: IntProperty(
        name="Background Frames",
        default=0,
        min=0,
        soft_max=120,
        description="Learn the background from the first N frames (the performer must not be in "
        "them yet) instead of clean plates; 0: off",
    )
    segmentation: EnumProperty(
        name="Segmentation",
        items=[
            ("BACKGROUND", "Clean Plates", "Subtract the clean plates (the folder below)"),
            ("PERSON", "Find the Person", "A learned person segmenter: no plate needed (real footage)"),
            (
                "TAKE",
                "Learn from the Take",
                "The background learnt from frames spread over the whole take: no plate "
                "needed, but the performer must move about",
            ),
        ],
        default="BACKGROUND",
    )
    carve: BoolProperty(
        name="Drop Bystanders",
        default=False,
        description="Cut every view to what the cameras agree on (a visual hull): a person or "
        "an object only one camera sees is dropped",
    )
    out: StringProperty(name="Take Folder", subtype="DIR_PATH", description="TAKE_DIR to write: a new or empty folder")
    overwrite: BoolProperty(
        name="Overwrite",
        default=False,
        description="Replace a take that Capture made in this folder before (never a folder of anything else)",
    )
    smooth: FloatProperty(name="Smoothing", default=1.0, min=0.0, soft_max=10.0)
    fps: FloatProperty(
        name="Frame Rate",
        default=0.0,
        min=0.0,
        description="Frames per second of the footage; 0 takes the videos' own rate",
    )
    refine: BoolProperty(
        name="Refine",
        default=True,
        description="Fit every frame to the silhouettes by posing the model's actor "
        "(much more accurate; about 2.5–3 CPU seconds per frame for 3 passes)",
    )
    refine_passes: IntProperty(
        name="Passes",
        default=3,
        min=1,
        soft_max=6,
        description="Refinement passes over the take, forwards and backwards",
    )
    refine_search: BoolProperty(
        name="Search",
        default=True,
        description="In the first pass, try each limb in the training poses' "
        "configurations and track the body facing the other way too "
        "(slower; without it a limb on the wrong side or a body facing "
        "the wrong way stays so)",
    )
    show_footage: BoolProperty(
        name="Show Footage",
        default=True,
        description="Afterwards, show the footage and the masks behind each calibrated camera "
        "(the calibration's cameras are added if the scene has none)",
    )

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self, width=420)

    def _command(self, context):
        return capture_command(
            pipeline_python(context),
            bpy.path.abspath(self.model),
            bpy.path.abspath(self.cameras),
            self.input_kind,
            bpy.path.abspath(self.input_path),
            bpy.path.abspath(self.out),
            bpy.path.abspath(self.background) if self.background else "",
            self.smooth,
            self.fps,
            refine=self.refine,
            refine_passes=self.refine_passes,
            refine_search=self.refine_search,
            segmentation=self.segmentation,
            overwrite=self.overwrite,
            background_frames=self.background_frames,
            carve=self.carve,
        )

    def _check_out(self):
        """The take folder refused here, before the pipeline starts, by the pipeline's own rule."""
        outputs = pipeline_module("core.outputs")
        if not self.out:
            raise pipeline_module("core.errors").PipelineError("set the take folder")
        outputs.check_output_dir(
            bpy.path.abspath(self.out), outputs.VERB_CAPTURE, self.overwrite, "Take Folder", "tick Overwrite"
        )

    def job_finished(self, context, job):
        if job.returncode != 0:
            self.report({"ERROR"}, f"Capture failed: {job.error_message()}")
            return {"CANCELLED"}
        take = Path(bpy.path.abspath(self.out)) / "capture.amc"
        try:
            obj, action = apply_take(context, take, fps=self.fps or take_fps(take.parent))
        except Exception as exc:  # noqa: BLE001 - reported to the user, never a traceback
            self.report({"ERROR"}, f"Capture finished but the take could not be applied: {exc}")
            return {"CANCELLED"}
        self.report({"INFO"}, f"Captured {action.name} onto {obj.name}")
        if self.show_footage:
            self._show_footage(context, take.parent)
        return {"FINISHED"}

    def _show_footage(self, context, take_dir):
        """The take's footage behind the cameras; a problem here is a warning, the take stands."""
        from . import cameras_blender, ops_footage

        try:
            if not cameras_blender.calibrated_cameras(context.scene):
                cameras_blender.load_into_scene(context.scene, bpy.path.abspath(self.cameras))
        except Exception as exc:  # noqa: BLE001 - reported to the user, never a traceback
            self.report({"WARNING"}, f"The take's cameras could not be added to show its footage: {exc}")
            return
        ops_footage.show_footage(self, context, str(take_dir), failure="WARNING")

    def execute(self, context):
        try:
            self._check_out()
            command = self._command(context)
        except pipeline_module("core.errors").PipelineError as exc:
            self.report({"ERROR"}, f"Capture refused: {exc}")
            return {"CANCELLED"}
        return self.run_job(context, command)


classes = (MocapPreferences, MOCAP_OT_apply_take, MOCAP_OT_capture)

register, unregister = bpy.utils.register_classes_factory(classes)
