"""An actor: a mesh with a fitted CMU skeleton and skin weights, built from a mesh or scan.

``build_actor`` runs the whole chain (scan → RBF mesh → body frame and joints → template
skeleton fitted with its bind pose → skin weights → rest-pose skin) and writes ACTOR_DIR
atomically:

=================  ============================================================
``actor.asf``      the template's hierarchy, DOFs, axes and rest (T-pose) directions;
                   bone lengths fitted to this actor
``bind.amc``       one frame: the pose the mesh stands in, root at the pelvis
``mesh.obj``       the mesh in that pose, metres, ASF axes (+Y up, facing +Z)
``weights.npz``    per-vertex bone weights (V, J) in ``bone_names`` order (root first),
                   and the rest-pose vertices the skinning starts from
``actor.blend``    armature + skinned mesh for Blender (Z-up), built in a child process
``fit_report.json`` what was detected and how well it fits
=================  ============================================================

``load_actor`` reads it back; :meth:`Actor.pose_vertices` deforms the mesh for any motion
(retargeted by bone name when it comes with another skeleton) by eq. (1)–(4), which is
what silhouette rendering needs.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core import (
    VERB_ACTOR_BUILD,
    FileFormatError,
    PipelineError,
    check_output_dir,
    output_directory,
    run_blender_job,
    write_text_atomic,
)
from ..motion import (
    Motion,
    Skeleton,
    forward_kinematics,
    read_amc,
    read_asf,
    rest_motion,
    retarget,
    write_amc,
    write_asf,
)
from ..scan import RBFSurface, pointcloud, read_mesh, simplify_mesh, write_obj
from . import skin_weights
from .skeleton_fit import SkeletonFitter, validate_points
from .skinning import LinearBlendSkin, bone_frames, unpose
from .template_fit import check_template

FORMAT_VERSION = 1
WEIGHT_METHODS = ("envelope", "heat")
ACTOR_FILES = ("actor.asf", "bind.amc", "mesh.obj", "weights.npz", "fit_report.json")


@dataclass
class Actor:
    skeleton: Skeleton
    bind: Motion
    vertices: np.ndarray  # bind pose, metres, ASF axes
    faces: np.ndarray
    weights: np.ndarray  # (V, J), columns in bone_names order
    bone_names: list[str]
    rest_vertices: np.ndarray
    path: Path | None = None
    report: dict = field(default_factory=dict)
    _skin: LinearBlendSkin | None = field(default=None, repr=False)

    @property
    def skin(self) -> LinearBlendSkin:
        if self._skin is None:
            names, rotations, origins = bone_frames(self.skeleton, rest_motion(self.skeleton))
            if names != self.bone_names:
                raise PipelineError("weights.npz bone order does not match actor.asf")
            self._skin = LinearBlendSkin(self.rest_vertices, self.weights, names, rotations[0], origins[0])
        return self._skin

    def motion_for(self, motion: Motion, skeleton: Skeleton | None = None) -> Motion:
        """``motion`` on this actor's skeleton (retargeted by bone name if it has its own)."""
        if skeleton is None or skeleton is self.skeleton:
            return motion
        return retarget(skeleton, motion, self.skeleton)

    def pose_vertices(self, motion: Motion, skeleton: Skeleton | None = None) -> np.ndarray:
        """Skinned vertices (F, V, 3) in metres, ASF axes, for every frame of ``motion``."""
        motion = self.motion_for(motion, skeleton)
        names, rotations, origins = bone_frames(self.skeleton, motion)
        return self.skin.deform(rotations, origins)


# --------------------------------------------------------------------------- loading


def load_actor(path) -> Actor:
    """Read an ACTOR_DIR written by :func:`build_actor`."""
    path = Path(path)
    if not path.is_dir():
        raise PipelineError(f"{path}: not an actor directory")
    for name in ACTOR_FILES[:4]:
        if not (path / name).is_file():
            raise FileFormatError(path / name, "missing from the actor directory")
    skeleton = read_asf(path / "actor.asf")
    bind = read_amc(path / "bind.amc", skeleton)
    vertices, faces = read_mesh(path / "mesh.obj")
    try:
        with np.load(path / "weights.npz", allow_pickle=False) as data:
            version = int(data["format_version"])
            weights = np.asarray(data["weights"], dtype=float)
            names = [str(n) for n in data["bone_names"]]
            rest_vertices = np.asarray(data["rest_vertices"], dtype=float)
    except (KeyError, ValueError, OSError) as exc:
        raise FileFormatError(path / "weights.npz", f"not an actor weights file ({exc})") from None
    if version > FORMAT_VERSION:
        raise FileFormatError(
            path / "weights.npz", f"format version {version} is newer than this program's {FORMAT_VERSION}"
        )
    expected = ["root", *skeleton.topological_order()]
    if names != expected:
        raise FileFormatError(path / "weights.npz", "bone names do not match actor.asf")
    if weights.shape != (len(vertices), len(names)) or rest_vertices.shape != vertices.shape:
        raise FileFormatError(
            path / "weights.npz",
            f"weights {weights.shape} / rest vertices "
            f"{rest_vertices.shape} do not match mesh.obj ({len(vertices)} vertices)",
        )
    report = {}
    if (path / "fit_report.json").is_file():
        report = json.loads((path / "fit_report.json").read_text(encoding="utf-8"))
    return Actor(skeleton, bind, vertices, faces, weights, names, rest_vertices, path, report)


def actor_digest(path) -> str:
    """What an actor folder holds, as a digest of the files that pose and draw it: an actor
    built or fitted again in the same folder is another actor."""
    digest = hashlib.sha256()
    for name in ACTOR_FILES[:4]:
        file = Path(path) / name
        if not file.is_file():
            raise FileFormatError(file, "missing from the actor directory")
        digest.update(name.encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()[:16]


# --------------------------------------------------------------------------- building


def _reconstruct(points, normals, progress):
    """Scan points → watertight mesh (the RBF implicit surface of §4.2) and its report."""
    validate_points(points)  # a clear error before an expensive fit of a bad scan
    progress(f"reconstructing a mesh from {len(points)} scan points (RBF implicit surface)")
    surface = RBFSurface().fit(points, normals)
    vertices, faces = surface.mesh()
    info = {
        "vertices": len(vertices),
        "faces": len(faces),
        "watertight": bool(surface.watertight_),
        "fit_error_max": float(surface.fit_error_max_),
        "evaluation_error_max": float(surface.evaluation_error_max_),
    }
    return vertices, faces, info


def _load_input(mesh, points, progress):
    if (mesh is None) == (points is None):
        raise PipelineError("give exactly one of a mesh (--mesh) or a scan (--points)")
    if mesh is not None:
        vertices, faces = pointcloud.read_mesh(mesh)
        return vertices, faces, {"input": str(mesh), "kind": "mesh"}
    cloud = pointcloud.read_point_cloud(points)
    vertices, faces, info = _reconstruct(cloud.points, cloud.normals, progress)
    return vertices, faces, {"input": str(points), "kind": "scan", "scan_points": len(cloud), "reconstruction": info}


def heat_weights_in_blender(vertices, faces, skeleton, bind, names, timeout=900):
    """Bone-heat weights (V, J) from Blender's ARMATURE_AUTO, run in a child process."""
    with tempfile.TemporaryDirectory(prefix="heat-") as tmp:
        tmp = Path(tmp)
        write_obj(tmp / "mesh.obj", vertices, faces)
        skeleton.source = "actor.asf"
        write_asf(skeleton, tmp / "actor.asf")
        write_amc(bind, skeleton, tmp / "bind.amc")
        result = run_blender_job(
            "actor_blender:heat_weights",
            timeout=timeout,
            echo=False,
            mesh_path=str(tmp / "mesh.obj"),
            asf_path=str(tmp / "actor.asf"),
            amc_path=str(tmp / "bind.amc"),
            out_path=str(tmp / "heat.npz"),
        )
        with np.load(tmp / "heat.npz", allow_pickle=False) as data:
            heat_names = [str(n) for n in data["bone_names"]]
            raw = np.asarray(data["weights"], dtype=float)
    out = np.zeros((len(vertices), len(names)))
    for j, name in enumerate(heat_names):
        if name in names:
            out[:, names.index(name)] = raw[:, j]
    return out, result


def write_blend_in_blender(actor_dir, out_path, timeout=900):
    return run_blender_job(
        "actor_blender:build_actor_blend", timeout=timeout, echo=False, actor_dir=str(actor_dir), out_path=str(out_path)
    )


def build_actor(
    out_dir,
    template,
    mesh=None,
    points=None,
    up=None,
    front=None,
    weights: str = "envelope",
    blend: bool = True,
    progress=print,
    max_faces: int | None = 40000,
    heat_function=None,
    blend_function=None,
    vertices_faces=None,
    overwrite: bool = False,
) -> dict:
    """Build ACTOR_DIR from a mesh or a scan and a template ASF; returns the fit report.

    ``out_dir`` follows :mod:`pipeline.core.outputs` (checked before any work): an earlier
    actor there is replaced only with ``overwrite``, a folder of anything else never.

    ``heat_function(vertices, faces, skeleton, bind, names) -> (weights, info)`` and
    ``blend_function(actor_dir, out_path)`` default to Blender child processes; the
    Blender add-on passes in-process versions. ``vertices_faces`` gives the geometry
    directly instead of a file (the add-on's selected object).
    """
    # scipy is only needed to build, not to load and pose an actor (Blender's Python has none)
    started = time.monotonic()
    check_output_dir(out_dir, VERB_ACTOR_BUILD, overwrite)
    if weights not in WEIGHT_METHODS:
        raise PipelineError(f"unknown weight method {weights!r} (expected one of {', '.join(WEIGHT_METHODS)})")
    template_path = Path(template)
    tpl = read_asf(template_path)
    check_template(tpl)
    if vertices_faces is not None:
        vertices, faces = (np.asarray(a) for a in vertices_faces)
        source = {"input": "<object>", "kind": "mesh" if len(faces) else "scan"}
        if not len(faces):
            vertices, faces, source["reconstruction"] = _reconstruct(vertices, None, progress)
    else:
        vertices, faces, source = _load_input(mesh, points, progress)
    if len(faces) == 0:
        raise PipelineError("the mesh has no faces")
    if max_faces and np.asarray(faces).shape[1] == 3 and len(faces) > max_faces:
        before = len(faces)
        vertices, faces = simplify_mesh(vertices, faces, max_faces)
        source["simplified_from_faces"] = int(before)
        progress(f"simplified the mesh from {before} to {len(faces)} triangles")
    progress(f"fitting {template_path.name} to {len(vertices)} vertices")
    fitter = SkeletonFitter(up=up, front=front).fit(vertices, faces, template=tpl)
    skeleton, bind = fitter.skeleton_, fitter.bind_
    skeleton.source = "actor.asf"
    skeleton.name = tpl.name
    canon = fitter.frame_.to_canonical(vertices)
    names, bind_rot, bind_origin = bone_frames(skeleton, bind)
    bind_pose = forward_kinematics(skeleton, bind)
    parents = skeleton.parents
    deforming = np.array([n != "root" and skeleton.bones[n].length > 0 for n in names])
    progress("computing envelope weights")
    envelope = skin_weights.envelope_weights(
        canon, bind_pose.starts[0], bind_pose.ends[0], names, parents, deforming=deforming
    )
    weight_info = {"method": weights}
    if weights == "heat":
        progress("computing bone-heat weights in Blender")
        function = heat_function or heat_weights_in_blender
        try:
            heat, info = function(canon, faces, skeleton, bind, names)
        except PipelineError as exc:
            progress(f"bone heat failed ({exc}); using envelope weights")
            final, merge = skin_weights.limit_influences(envelope), {"fallback": f"envelope (bone heat failed: {exc})"}
        else:
            final, merge = skin_weights.merge_heat_with_envelope(heat, envelope, names, deforming)
            merge["blender"] = info
        weight_info.update(merge)
        if merge.get("fallback", "none") != "none":
            progress(f"bone heat: {merge['fallback']}")
    else:
        final = envelope
    final = final.astype(np.float32).astype(float)
    final /= final.sum(axis=1, keepdims=True)
    _, rest_rot, rest_origin = bone_frames(skeleton, rest_motion(skeleton))
    rest_vertices, degenerate = unpose(canon, final, bind_rot[0], bind_origin[0], rest_rot[0], rest_origin[0])
    skin = LinearBlendSkin(rest_vertices, final, names, rest_rot[0], rest_origin[0])
    rebuilt = skin.deform(bind_rot[0], bind_origin[0])[0]
    report = _report(
        fitter,
        skeleton,
        bind_pose,
        source,
        canon,
        faces,
        final,
        names,
        weight_info,
        degenerate,
        float(np.abs(rebuilt - canon).max()),
    )
    with output_directory(out_dir, VERB_ACTOR_BUILD, overwrite) as tmp:
        actor = Actor(skeleton, bind, canon, faces, final, names, rest_vertices)
        write_actor(
            tmp, actor, weights, report, [f"built from {source['input']}"], blend, blend_function, progress, started
        )
    return report


def write_actor(
    folder,
    actor: Actor,
    method: str,
    report: dict,
    comments=(),
    blend=True,
    blend_function=None,
    progress=print,
    started=None,
) -> None:
    """The files of an actor folder (:data:`ACTOR_FILES`, and actor.blend with ``blend``)
    written into ``folder``, the temporary folder of an :func:`output_directory`;
    ``report`` is written as fit_report.json, gaining the .blend's record and the seconds
    since ``started``."""
    folder = Path(folder)
    write_asf(actor.skeleton, folder / "actor.asf")
    write_amc(actor.bind, actor.skeleton, folder / "bind.amc")
    write_obj(
        folder / "mesh.obj",
        actor.vertices,
        actor.faces,
        comments=["actor mesh in its bind pose (bind.amc): metres, +Y up, facing +Z", *comments],
    )
    np.savez(
        folder / "weights.npz",
        format_version=np.array(FORMAT_VERSION),
        weights=np.asarray(actor.weights).astype(np.float32),
        bone_names=np.array(actor.bone_names),
        rest_vertices=actor.rest_vertices,
        method=np.array(method),
    )
    # the report goes in before the .blend so the Blender side can read a complete actor
    write_text_atomic(folder / "fit_report.json", json.dumps(report, indent=1))
    if blend:
        progress("building actor.blend in Blender")
        report["blend"] = (blend_function or write_blend_in_blender)(folder, folder / "actor.blend")
    if started is not None:
        report["seconds"] = round(time.monotonic() - started, 2)
    write_text_atomic(folder / "fit_report.json", json.dumps(report, indent=1))


def _round(v, nd=4):
    return [round(float(x), nd) for x in np.asarray(v).ravel()]


def _report(fitter, skeleton, bind_pose, source, canon, faces, weights, names, weight_info, degenerate, rebuild_error):
    frame = fitter.frame_
    landmarks = {k: _round(v) for k, v in fitter.joints_.items()}
    lengths = {name: round(bone.length * skeleton.scale, 4) for name, bone in skeleton.bones.items()}
    misses = []
    for bone, target in fitter.targets_.items():
        if bone in fitter.residuals_:
            continue
        j = bind_pose.index(bone)
        misses.append(float(np.linalg.norm(bind_pose.ends[0, j] - target)))
    influences = (weights > 0).sum(axis=1)
    return {
        "format_version": FORMAT_VERSION,
        "source": source,
        "frame": {
            "up": _round(frame.rotation[1]),
            "front": _round(frame.rotation[2]),
            "left": _round(frame.rotation[0]),
            "origin": _round(frame.origin),
            "up_source": frame.up_source,
            "front_source": frame.front_source,
        },
        "height_m": round(float(fitter.info_["height_m"]), 4),
        "crotch_m": round(float(fitter.info_["crotch_m"]), 4),
        "elbow_bend_deg": {k: round(float(v), 1) for k, v in fitter.info_["bend_deg"].items()},
        "landmarks_m": landmarks,
        "bone_lengths_m": lengths,
        "unreached_bones": fitter.residuals_,
        "bind_fk_max_miss_m": round(max(misses), 5),
        "mesh": {"vertices": int(len(canon)), "faces": int(len(faces))},
        "weights": {
            **weight_info,
            "max_influences": int(influences.max()),
            "mean_influences": round(float(influences.mean()), 2),
            "bones_with_weight": [n for n, col in zip(names, weights.T) if col.max() > 0],
        },
        "rest_pose": {"degenerate_vertices": degenerate, "bind_rebuild_max_error_m": round(rebuild_error, 7)},
    }


def summary_lines(report: dict) -> list[str]:
    """The short printed version of the fit report."""
    f = report["frame"]
    lm = report["landmarks_m"]
    lines = [
        f"actor: {report['height_m']:.3f} m tall, up {f['up']} ({f['up_source']}), "
        f"front {f['front']} ({f['front_source']})",
        f"joints: hips {lm['lhip'][1]:.3f} m, knees {lm['lknee'][1]:.3f} m, shoulders "
        f"{lm['lshoulder'][1]:.3f} m, neck {lm['neck'][1]:.3f} m; elbow bend "
        f"{report['elbow_bend_deg']['l']:.0f}/{report['elbow_bend_deg']['r']:.0f} deg",
        f"bind pose: FK lands within {1000 * report['bind_fk_max_miss_m']:.1f} mm of every fitted "
        f"joint"
        + (f" (unreached by DOFs: {', '.join(report['unreached_bones'])})" if report["unreached_bones"] else ""),
        f"weights: {report['weights']['method']}"
        + (f", fallback {report['weights']['fallback']}" if report["weights"].get("fallback", "none") != "none" else "")
        + f", {report['weights']['mean_influences']:.1f} bones per vertex on average",
    ]
    degenerate = report["rest_pose"]["degenerate_vertices"]
    if degenerate:
        lines.append(
            f"warning: {degenerate} vertices blend bones turned too far apart to unpose "
            f"exactly; the bind pose rebuilds them within "
            f"{1000 * report['rest_pose']['bind_rebuild_max_error_m']:.1f} mm"
        )
    return lines
