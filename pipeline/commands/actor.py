"""Verbs on actors: ``actor simulate-scan`` (mesh → laser scan), ``actor reconstruct``
(scan → watertight mesh by the RBF implicit surface of §4.2), ``actor build`` (mesh →
rigged, skinned actor) and ``actor fit`` (actor + a captured take → the actor reshaped to
the take's performer).

Each sub-verb has a ``_register_<name>(actions)`` function; a new one is added to
``SUBVERBS`` below.
"""

from __future__ import annotations

from pathlib import Path

from ..core import PipelineError, check_output_file
from .flags import add_overwrite, fraction, int_at_least, non_negative_float, positive_float

# --------------------------------------------------------------------------- simulate-scan


def _register_simulate_scan(actions):
    p = actions.add_parser(
        "simulate-scan",
        help="simulate a laser scan (front + back range images) of a mesh",
        description="Cast the rays of a terrestrial laser scanner (one range image per scanner "
        "position, first hit only) at a mesh in metres, add Gaussian range noise and outliers, "
        "and write the merged point cloud without normals.",
    )
    p.add_argument("mesh", type=Path, help="actor mesh (.obj or .ply, metres)")
    p.add_argument("--out", type=Path, required=True, help="point cloud to write (.ply or .xyz)")
    p.add_argument(
        "--views",
        default="front,back",
        help="scanner positions: front, back, left, right or azimuths in degrees "
        "about the up axis, comma-separated (default: front,back)",
    )
    p.add_argument(
        "--noise-mm",
        type=non_negative_float,
        default=2.0,
        help="standard deviation of the range noise along each ray, mm (default 2)",
    )
    p.add_argument(
        "--outliers", type=fraction, default=0.001, help="fraction of points that are outliers (default 0.001)"
    )
    p.add_argument(
        "--points",
        type=int_at_least(10),
        default=100_000,
        help="about how many surface points over all views; sets the scanner's angular step (default 100000)",
    )
    p.add_argument("--up", default="auto", help="up axis of the mesh, e.g. +Y or +Z (default: detect)")
    p.add_argument("--front", default="auto", help="axis the actor faces, e.g. +Z or -Y (default: detect)")
    p.add_argument(
        "--distance",
        type=positive_float,
        default=None,
        help="scanner distance from the actor, metres (default 1.5 x actor height)",
    )
    p.add_argument(
        "--height",
        type=non_negative_float,
        default=0.9,
        help="scanner height as a fraction of the actor's height (default 0.9)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--ascii", action="store_true", help="write ASCII instead of binary PLY")
    add_overwrite(p, "an existing point cloud file")
    p.set_defaults(func=_simulate_scan)


def _simulate_scan(args):
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..scan import pointcloud
    from ..scan import scan_simulator as sim

    check_output_file(args.out, args.overwrite)
    vertices, faces = pointcloud.read_mesh(args.mesh)
    up = None if args.up == "auto" else sim.parse_axis(args.up)
    front = None if args.front == "auto" else sim.parse_axis(args.front)
    scan = sim.simulate_scan(
        vertices,
        faces,
        views=args.views,
        up=up,
        front=front,
        n_points=args.points,
        noise_mm=args.noise_mm,
        outliers=args.outliers,
        distance=args.distance,
        height=args.height,
        seed=args.seed,
    )
    comments = [
        f"simulated laser scan of {args.mesh.name}: views {args.views}, "
        f"noise {args.noise_mm:g} mm, outliers {args.outliers:g}, seed {args.seed}",
        f"up {sim.axis_name(scan.up)} front {sim.axis_name(scan.front)}",
    ]
    comments += [f"scanner {i} at {x:.4f} {y:.4f} {z:.4f}" for i, (x, y, z) in enumerate(scan.scanners)]
    pointcloud.write_point_cloud(args.out, scan.points, binary=not args.ascii, comments=comments)
    counts = [int((scan.view == i).sum()) for i in range(len(scan.scanners))]
    print(
        f"scan: {len(scan.points)} points ({', '.join(map(str, counts))} per view, "
        f"{scan.n_outliers} outliers), up {sim.axis_name(scan.up)}, front "
        f"{sim.axis_name(scan.front)}, step {scan.pitch * 1e3:.3g} mrad -> {args.out}"
    )
    return 0


# --------------------------------------------------------------------------- reconstruct


def _register_reconstruct(actions):
    p = actions.add_parser(
        "reconstruct",
        help="scan point cloud -> watertight mesh (RBF implicit surface)",
        description="Fit an RBF implicit surface to a scanned point cloud (report §4.2: scan "
        "points at f = 0, off-surface points at f = ±d along estimated normals, system (6)-(7), "
        "solved fast by centre reduction, a greedy global fit and a partition of unity of local "
        "fits), then extract its zero level set as a closed, outward-oriented triangle mesh.",
    )
    p.add_argument("scan", type=Path, help="point cloud (.ply, .xyz/.txt/.pts, .obj vertices)")
    p.add_argument("--out", type=Path, required=True, help="mesh to write (.obj or .ply)")
    p.add_argument(
        "--grid-spacing",
        type=positive_float,
        default=None,
        help="marching-cubes step in the scan's units (default: from the point spacing)",
    )
    p.add_argument(
        "--use-normals",
        action="store_true",
        help="trust the file's normals as oriented outwards instead of estimating them",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    add_overwrite(p, "an existing mesh file")
    p.set_defaults(func=_reconstruct)


def _reconstruct(args):
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..scan import RBFSurface, pointcloud

    suffix = args.out.suffix.lower()
    if suffix not in pointcloud.MESH_SUFFIXES:
        raise PipelineError(f"{args.out}: cannot write meshes as {suffix!r} (use .obj or .ply)")
    check_output_file(args.out, args.overwrite)
    cloud = pointcloud.read_point_cloud(args.scan)
    normals = cloud.normals if args.use_normals else None
    if args.use_normals and normals is None:
        raise PipelineError(f"{args.scan}: --use-normals given but the file has no normals")
    surface = RBFSurface(verbose=not args.quiet).fit(cloud.points, normals)
    vertices, faces = surface.mesh(args.grid_spacing)
    comments = [
        f"RBF implicit surface of {args.scan.name} ({len(cloud)} points)",
        f"fitting error max {surface.fit_error_max_:.6g} rms {surface.fit_error_rms_:.6g}; "
        f"evaluation error max {surface.evaluation_error_max_:.6g}",
    ]
    pointcloud.write_mesh(args.out, vertices, faces, comments=comments)
    print(
        f"mesh: {len(vertices)} vertices, {len(faces)} triangles, "
        f"{'watertight' if surface.watertight_ else 'NOT watertight'}; fitting error (eq. 9) "
        f"max {surface.fit_error_max_:.4g} rms {surface.fit_error_rms_:.4g}; evaluation error "
        f"(eq. 10) max {surface.evaluation_error_max_:.4g} -> {args.out}"
    )
    return 0


# --------------------------------------------------------------------------- build


def _register_build(actions):
    p = actions.add_parser(
        "build",
        help="mesh or scan + template ASF -> rigged, skinned actor directory",
        description="Fit a CMU-style template skeleton inside an actor's mesh (or a scan, "
        "reconstructed first) from the geometry alone, compute skin weights and write "
        "ACTOR_DIR: actor.asf (template hierarchy and DOFs, fitted lengths), bind.amc (the "
        "mesh's pose), mesh.obj (metres, +Y up), weights.npz, actor.blend (armature + skinned "
        "mesh, Z-up) and fit_report.json. Nothing is left behind on error.",
    )
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--mesh", type=Path, help="actor mesh (.obj or .ply, metres)")
    source.add_argument(
        "--points",
        type=Path,
        help="scan point cloud (.ply, .xyz, ...): reconstructed into a mesh first (RBF implicit surface)",
    )
    p.add_argument(
        "--asf", type=Path, required=True, help="template skeleton (CMU-style ASF) whose hierarchy and DOFs to keep"
    )
    p.add_argument("--out", type=Path, required=True, help="actor directory to write")
    p.add_argument("--up", default=None, help="up axis of the input, e.g. +Y or +Z (default: detect)")
    p.add_argument("--front", default=None, help="axis the actor faces, e.g. +Z or -Y (default: detect)")
    p.add_argument(
        "--weights",
        choices=("envelope", "heat"),
        default="heat",
        help="skin weights: Blender's bone heat, falling back to envelopes where heat "
        "fails (default; fewer shoulder artefacts on raised arms), or the capsule "
        "envelopes of the report's §3.4",
    )
    p.add_argument("--no-blend", action="store_true", help="skip actor.blend (no Blender needed)")
    p.add_argument(
        "--max-faces",
        type=int_at_least(100),
        default=40000,
        help="simplify denser meshes (a reconstructed scan) to about this many triangles; "
        "rendering and skinning cost grows with the count (default 40000)",
    )
    add_overwrite(p, "an actor folder that 'actor build' made before (never a folder of anything else)")
    p.set_defaults(func=_build)


def _build(args):
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..actor import build_actor, summary_lines

    report = build_actor(
        args.out,
        args.asf,
        mesh=args.mesh,
        points=args.points,
        up=args.up,
        front=args.front,
        weights=args.weights,
        blend=not args.no_blend,
        max_faces=args.max_faces,
        overwrite=args.overwrite,
        progress=lambda message: print(message, flush=True),
    )
    for line in summary_lines(report):
        print(line)
    print(f"actor -> {args.out} ({report['seconds']:.1f} s)")
    return 0


# --------------------------------------------------------------------------- fit


def _register_fit(actions):
    p = actions.add_parser(
        "fit",
        help="actor + a captured take of the performer -> the actor reshaped to the performer",
        description="Reshape an actor to the performer of a take that 'capture' wrote with a "
        "model of that actor: the lengths of its legs, arms, spine, neck, shoulders and hips "
        "(bones and skin) and the thickness of its legs, arms, trunk and head (the skin's "
        "distance from its bones), fitted to the outlines of the take's masks in every camera, "
        "in turns with refining the take's poses on the reshaped actor. Record a few seconds of "
        "the performer standing in a T-pose for it. Writes an actor folder like 'actor build', "
        "its fit_report.json gaining 'proportions' (the factors, the take's IoU before and after).",
    )
    p.add_argument("actor", type=Path, help="actor folder (from 'actor build') the take's model was trained on")
    p.add_argument("--take", type=Path, required=True, help="take folder written by 'capture'")
    p.add_argument("--cameras", type=Path, required=True, help="the calibration the take was captured in")
    p.add_argument("--out", type=Path, required=True, help="actor folder to write")
    p.add_argument(
        "--frames", type=int_at_least(1), default=8, help="frames of the take to fit on, spread over it (default 8)"
    )
    p.add_argument(
        "--passes",
        type=int_at_least(0),
        default=2,
        help="passes of refining the frames' poses on the reshaped actor, each followed by a "
        "shape fit; 0: the shape alone on the captured poses (default 2)",
    )
    p.add_argument(
        "--refine-cameras",
        action="store_true",
        help="also correct each camera's pose a little (a turn and a move, with a prior) with the shape, and "
        "write the corrected calibration as OUT/calibration.toml: render, train and capture in it",
    )
    p.add_argument("--no-blend", action="store_true", help="skip actor.blend (no Blender needed)")
    add_overwrite(p, "an actor folder that 'actor fit' made before (never a folder of anything else)")
    p.set_defaults(func=_fit)


def _fit(args):
    # deferred: a verb loads its stage only when it runs, so `--help` and the other verbs start fast
    from ..capture import fit_actor_to_take

    record = fit_actor_to_take(
        args.actor,
        args.take,
        args.cameras,
        args.out,
        frames=args.frames,
        passes=args.passes,
        overwrite=args.overwrite,
        blend=not args.no_blend,
        refine_cameras=args.refine_cameras,
        progress=lambda message: print(message, flush=True),
    )
    print(f"actor -> {args.out} ({record['seconds']:.1f} s)")
    return 0


SUBVERBS = (_register_simulate_scan, _register_reconstruct, _register_build, _register_fit)


def register(subparsers):
    parser = subparsers.add_parser(
        "actor",
        help="actor meshes: simulate a scan, reconstruct a mesh from a scan, build a rigged actor, "
        "fit an actor to a performer",
        description="Actor meshes: simulate-scan (mesh -> laser scan point cloud), "
        "reconstruct (scan -> watertight RBF mesh), build (mesh -> rigged, skinned actor) and "
        "fit (actor + a captured take -> the actor reshaped to the take's performer).",
    )
    actions = parser.add_subparsers(dest="actor_verb", metavar="SUBVERB")
    actions.required = True
    for add in SUBVERBS:
        add(actions)
