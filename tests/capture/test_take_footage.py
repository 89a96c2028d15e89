"""A captured take's footage and masks behind the calibrated cameras in Blender: after the
Capture operator, and by Show Footage for a take captured from videos with offsets."""

import cv2
import numpy as np
from support import ASSETS, run_bpy, run_cli

from pipeline.capture.take_footage import blender_background_placement, take_footage
from pipeline.render.dataset import open_dataset

CALIB = ASSETS / "calib" / "pose2sim_Calib_scene.toml"

# every calibrated camera's background images, and the file an image sequence shows at
# some scene frames (Blender works that out itself as the frame changes)
BACKGROUNDS = """
def backgrounds(frames):
    out = {}
    for obj in [o for o in bpy.context.scene.objects if o.get("mocap_calibration") is not None]:
        entries = []
        for bg in obj.data.background_images:
            entry = {"source": bg.source, "alpha": bg.alpha, "depth": bg.display_depth}
            if bg.source == "IMAGE":
                u = bg.image_user
                entry.update(path=bpy.path.abspath(bg.image.filepath), kind=bg.image.source,
                             start=u.frame_start, offset=u.frame_offset, duration=u.frame_duration, shows={})
                for f in frames:
                    bpy.context.scene.frame_set(f)
                    entry["shows"][f] = u.frame_current
            else:
                entry.update(path=bpy.path.abspath(bg.clip.filepath), start=bg.clip.frame_start,
                             offset=bg.clip.frame_offset, duration=bg.clip.frame_duration)
            entries.append(entry)
        out[obj["mocap_calibration"]["name"]] = {"show": obj.data.show_background_images, "images": entries}
    return out
"""


def test_capture_operator_puts_the_footage_and_masks_behind_its_cameras(trained, tmp_path):
    test = open_dataset(trained / "test")
    cams = test.camera_names
    late = cams[1]  # this camera's files start two frames later
    masks = tmp_path / "footage"
    for cam in cams:
        (masks / cam).mkdir(parents=True)
        for i, mask in enumerate(list(test.masks(cam))[:12]):
            if cam != late or i >= 2:
                cv2.imwrite(str(masks / cam / f"shot_{11 + i:05d}.png"), mask)
    take = tmp_path / "take"
    result = run_bpy(
        BACKGROUNDS
        + f"""
import blender_addon
blender_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.mocap.capture(model={str(trained / "model")!r}, cameras={str(CALIB)!r}, input_kind='MASKS',
                          input_path={str(masks)!r}, out={str(take)!r}, fps=20, refine=False)
emit({{"result": list(r), "start": bpy.context.scene.frame_start, "bg": backgrounds([1, 3, 12])}})
""",
        timeout=600,
    )
    assert result["result"] == ["FINISHED"] and result["start"] == 1
    assert sorted(result["bg"]) == sorted(cams)
    for cam, shown in result["bg"].items():
        assert shown["show"]
        footage, mask = shown["images"]
        first = 13 if cam == late else 11
        assert footage["path"] == str(masks / cam / f"shot_{first:05d}.png") and footage["kind"] == "SEQUENCE"
        assert mask["path"] == str(take / "masks" / cam / f"{first:06d}.png") and mask["kind"] == "SEQUENCE"
        assert footage["depth"] == mask["depth"] == "BACK" and mask["alpha"] < footage["alpha"] < 1
        for entry in (footage, mask):
            # scene frame 1 holds the take's first frame, 11: scene frame f shows file 10 + f
            assert entry["duration"] == 23 - first
            shows = {int(f): n for f, n in entry["shows"].items()}
            assert shows[3] == 13 and shows[12] == 22
            if cam != late:
                assert shows[1] == 11
            assert entry["start"] == first - 10


def test_show_footage_lines_up_videos_with_offsets_and_a_first_frame(trained, tmp_path):
    test = open_dataset(trained / "test")
    cams = test.camera_names
    early = cams[2]  # its video has two frames more at the start: --offset early=2
    videos = []
    for cam in cams:
        frames = [cv2.cvtColor(m, cv2.COLOR_GRAY2BGR) for m in list(test.masks(cam))[:10]]
        path = tmp_path / f"{cam}.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 20, frames[0].shape[1::-1])
        for image in [np.zeros_like(frames[0])] * (5 if cam == early else 3) + frames:  # plates first
            writer.write(image)
        writer.release()
        videos.append(f"{cam}={path}")
    take = tmp_path / "take"
    proc = run_cli(
        "capture", trained / "model", "--cameras", CALIB, "--videos", *videos, "--background-frames", "3",
        "--first-frame", "100", "--offset", f"{early}=2", "--trim", "--out", take,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    plan = take_footage(take)
    assert plan.first_frame == 100 and plan.footage[early].take_frame == 98 and plan.footage[cams[0]].take_frame == 100
    result = run_bpy(
        BACKGROUNDS
        + f"""
import blender_addon
from blender_addon import cameras_blender, ops_capture
blender_addon.register()
bpy.ops.wm.read_factory_settings(use_empty=True)
cameras_blender.load_into_scene(bpy.context.scene, {str(CALIB)!r})
arm, action = ops_capture.apply_take(bpy.context, {str(take / "capture.amc")!r})
bpy.ops.mocap.show_footage(masks=False, footage_alpha=0.5)
first_key = action.frame_range[0]
emit({{"bg": backgrounds([]), "first_key": first_key}})
""",
        timeout=600,
    )
    assert result["first_key"] == 1
    for cam, shown in result["bg"].items():
        assert shown["show"] and len(shown["images"]) == 1
        clip = shown["images"][0]
        assert clip["source"] == "MOVIE_CLIP" and clip["path"] == str(tmp_path / f"{cam}.avi")
        assert clip["alpha"] == 0.5 and clip["offset"] == 0
        # the video's first frame is take frame 100 (98 for the early camera), the take's
        # first frame 100 sits at scene frame 1
        assert clip["start"] == (-1 if cam == early else 1)
        assert clip["duration"] == (15 if cam == early else 13)


def test_placed_footage_is_drawn_over_the_part_of_the_frame_it_covers():
    def K(w, h, f=1000.0):
        return np.array([[f, 0, w / 2 - 0.5], [0, f, h / 2 - 0.5], [0, 0, 1]])

    # footage of the calibrated size: the whole frame
    assert blender_background_placement((0, 0, 1, 1), K(1920, 1080), (1920, 1080)) == (1, 0, 0)
    # the top-right quarter of a landscape frame: half its size, its centre a quarter of the
    # width right and a quarter of the height up (Blender divides y by the frame's aspect)
    scale, x, y = blender_background_placement((0.5, 0, 0.5, 0.5), K(1920, 1080), (1920, 1080))
    assert (scale, x, y) == (0.5, 0.25, 0.25)
    # a portrait video 8 columns narrower than its calibration, at the left edge: its
    # centre 4 of the frame's 1088 columns left of the frame's (Blender multiplies x by the
    # frame's aspect, and the frame is that wide under vertical fit)
    scale, x, y = blender_background_placement((0, 0, 1080 / 1088, 1), K(1088, 1920), (1088, 1920))
    assert scale == 1 and abs(x - (-4 / 1088)) < 1e-12 and y == 0
