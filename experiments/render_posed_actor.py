"""A picture of a built actor posed by a CMU take, rendered with Blender Workbench.

    .venv/bin/python experiments/render_posed_actor.py ACTOR_DIR TAKE.amc FRAME OUT.png

Opens ACTOR_DIR/actor.blend, imports the take with the add-on's Acclaim importer onto the
actor's rig (as a user would), moves to FRAME and renders the skinned mesh from the front
and the side. Used for the README's picture of a posed actor.
"""

import math
import sys
from pathlib import Path


def main(actor_dir, take, frame, out):
    import bpy
    from mathutils import Vector

    from blender_addon import acclaim_blender
    from pipeline.motion.acclaim import load_motion
    from pipeline.motion.kinematics import retarget

    bpy.ops.wm.open_mainfile(filepath=str(Path(actor_dir) / "actor.blend"))
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    body = next(o for o in bpy.data.objects if o.type == "MESH")
    skeleton = acclaim_blender.stored_skeleton(rig)
    source, motion = load_motion(take)
    motion = retarget(source, motion, skeleton)
    motion.channels["root"][:, :3] = motion.channels["root"][:1, :3]  # keep it in frame
    acclaim_blender.apply_motion(rig, skeleton, motion, fps=120, action_name=Path(take).stem)
    scene = bpy.context.scene
    scene.frame_set(int(frame))
    depsgraph = bpy.context.evaluated_depsgraph_get()
    mesh = body.evaluated_get(depsgraph).to_mesh()
    points = [body.matrix_world @ v.co for v in mesh.vertices]
    lo = Vector([min(p[i] for p in points) for i in range(3)])
    hi = Vector([max(p[i] for p in points) for i in range(3)])
    centre, height = (lo + hi) / 2, (hi - lo).z
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "SINGLE"
    scene.display.shading.single_color = (0.75, 0.62, 0.52)
    scene.display.shading.show_cavity = True
    scene.render.resolution_x, scene.render.resolution_y = 480, 720
    scene.render.film_transparent = False
    scene.world = scene.world or bpy.data.worlds.new("World")
    cam_data = bpy.data.cameras.new("view")
    cam_data.lens = 50
    cam = bpy.data.objects.new("view", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    distance = 2.2 * height
    for name, angle in (("front", 0.0), ("side", 90.0)):
        a = math.radians(angle)
        cam.location = centre + Vector((distance * math.sin(a), -distance * math.cos(a), 0.1 * height))
        direction = centre - cam.location
        cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
        scene.render.filepath = str(out.with_name(f"{out.stem}_{name}.png"))
        bpy.ops.render.render(write_still=True)
    import cv2
    import numpy as np

    views = [cv2.imread(str(out.with_name(f"{out.stem}_{n}.png"))) for n in ("front", "side")]
    cv2.imwrite(str(out), np.concatenate(views, axis=1))
    for n in ("front", "side"):
        out.with_name(f"{out.stem}_{n}.png").unlink()
    print(f"wrote {out}")


if __name__ == "__main__":
    if len(sys.argv) != 5:
        print(__doc__)
        raise SystemExit(2)
    main(*sys.argv[1:])
