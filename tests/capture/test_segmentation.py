"""Background subtraction on synthetic colour frames with known silhouettes.

Scene: a textured background (multi-scale colour noise, a gradient, furniture-like
blocks), a person-like figure drawn with shading and texture, a soft shadow on the floor
beside the feet, and sensor noise.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.capture.footage import QualityRecord
from pipeline.capture.segmentation import BackgroundSegmenter, iou, mask_flags
from pipeline.core.errors import PipelineError

H, W = 480, 640


def background_image(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W, 3), np.float32)
    # Texture mostly in brightness with some colour, as in a room (walls, floor, clutter).
    for scale, amp in ((64, 40.0), (16, 20.0), (4, 8.0)):
        small = rng.normal(0, 1, (H // scale + 2, W // scale + 2, 1)) * [1.0, 1.0, 1.0] + 0.4 * rng.normal(
            0, 1, (H // scale + 2, W // scale + 2, 3)
        )
        img += amp * cv2.resize(small.astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    yy, xx = np.mgrid[0:H, 0:W]
    img += (110 + 40 * xx / W + 20 * yy / H)[..., None] * rng.uniform(0.7, 1.2, 3)
    for _ in range(6):  # blocks: shelves, a door, posters
        x0, y0 = rng.integers(0, W - 60), rng.integers(0, H - 60)
        w, h = rng.integers(20, 120, 2)
        img[y0 : y0 + h, x0 : x0 + w] = rng.uniform(40, 220, 3)
    return np.clip(img, 0, 255)


def person_mask(cx: float, top: float, scale: float = 1.0, arm_up: bool = False) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    s = scale

    def pt(x, y):
        return int(round(cx + x * s)), int(round(top + y * s))

    cv2.circle(m, pt(0, 25), int(22 * s), 1, -1)  # head
    cv2.ellipse(m, pt(0, 120), (int(40 * s), int(75 * s)), 0, 0, 360, 1, -1)  # torso
    cv2.line(m, pt(-35, 65), pt(-60, 150 if not arm_up else -10), 1, int(16 * s))  # arms
    cv2.line(m, pt(35, 65), pt(62, 175), 1, int(16 * s))
    cv2.line(m, pt(-18, 180), pt(-28, 320), 1, int(22 * s))  # legs
    cv2.line(m, pt(18, 180), pt(30, 320), 1, int(22 * s))
    return m.astype(bool)


def render_frame(background, mask, seed, shadow_at=None, gain=1.0, noise=3.0):
    rng = np.random.default_rng(seed)
    img = background.copy()
    if shadow_at is not None:  # a soft shadow on the floor: darker, same chroma
        shade = np.zeros((H, W), np.float32)
        cv2.ellipse(shade, shadow_at, (90, 16), 0, 0, 360, 1.0, -1)
        shade = cv2.GaussianBlur(shade, (0, 0), 5)
        img *= (1.0 - 0.45 * shade)[..., None]
    yy, xx = np.nonzero(mask)
    if xx.size == 0:
        return np.clip(img * gain + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
    # Clothing: a base colour, lit from the left (shading across the body) with fabric texture.
    base = np.array([60.0, 90.0, 170.0]) if seed % 2 == 0 else np.array([150.0, 70.0, 40.0])
    light = 0.6 + 0.5 * (1 - (xx - xx.min()) / max(1, np.ptp(xx)))
    texture = rng.normal(1.0, 0.05, xx.size)
    img[yy, xx] = base * (light * texture)[:, None]
    img = img * gain + rng.normal(0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene():
    bg = background_image(1)
    truth = person_mask(300, 100)
    return bg, truth


def _plate_segmenter(bg):
    plate = np.clip(bg + np.random.default_rng(99).normal(0, 3, bg.shape), 0, 255).astype(np.uint8)
    return BackgroundSegmenter().fit_plates({"cam": plate})


@pytest.mark.parametrize("background_seed", [1, 5])
def test_clean_plate_with_shadow_and_noise(scene, background_seed):
    _, truth = scene
    bg = background_image(background_seed)
    frame = render_frame(bg, truth, seed=2, shadow_at=(390, 425))
    seg = _plate_segmenter(bg)
    mask, flags = seg.segment("cam", frame)
    assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert iou(mask, truth) >= 0.95
    assert flags == []
    # Without shadow suppression the shadow joins the silhouette: the suppression matters.
    raw = BackgroundSegmenter(shadow_suppression=False).fit_plates(seg_plates(seg))
    mask_raw, _ = raw.segment("cam", frame)
    assert iou(mask_raw, truth) < iou(mask, truth) - 0.03


def grain(seed, base) -> np.ndarray:
    """A dark textured surface (gravel floor, woven cloth): ``base`` BGR times multi-scale grain."""
    rng = np.random.default_rng(seed)
    grain = np.zeros((H, W), np.float32)
    for scale, amp in ((16, 0.10), (4, 0.20), (2, 0.12)):
        small = rng.normal(0, 1, (H // scale + 2, W // scale + 2)).astype(np.float32)
        grain += amp * cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    return np.asarray(base, np.float32) * (1.0 + grain)[..., None]


def _jpeg(image, quality=80):
    ok, buf = cv2.imencode(".jpg", np.clip(image, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)


@pytest.mark.parametrize("seed", [30, 40])
def test_dark_textured_cloth_stays_and_its_textured_shadow_goes(seed):
    # Dark blue-grey floor, a person in a cloth of the floor's hue at 0.6 of its brightness
    # (so every cloth pixel is shadow-like in brightness and chroma), and a soft shadow
    # halving the floor's light beside the feet; sensor noise and JPEG on frame and plate.
    base = (75.0, 60.0, 55.0)
    floor = grain(seed, base)
    truth = person_mask(300, 100)
    shade = np.zeros((H, W), np.float32)
    cv2.ellipse(shade, (400, 428), (100, 18), 0, 0, 360, 1.0, -1)
    shade = cv2.GaussianBlur(shade, (0, 0), 4)
    frame = floor * (1.0 - 0.5 * shade)[..., None]
    frame[truth] = grain(seed + 1, np.asarray(base) * 0.6)[truth]
    rng = np.random.default_rng(seed)
    frame = _jpeg(frame + rng.normal(0, 4, frame.shape))
    plate = {"cam": _jpeg(floor + rng.normal(0, 4, floor.shape))}
    in_shadow = (shade > 0.3) & ~truth

    mask = BackgroundSegmenter().fit_plates(plate).segment("cam", frame)[0] > 0
    assert iou(mask, truth) >= 0.9
    assert mask[in_shadow].mean() < 0.05
    # Brightness and chroma alone take the cloth for shadow; without suppression the
    # shadow joins the person.
    colour_only = BackgroundSegmenter(shadow_texture=False).fit_plates(plate).segment("cam", frame)[0]
    assert iou(colour_only, truth) < 0.5
    unsuppressed = BackgroundSegmenter(shadow_suppression=False).fit_plates(plate).segment("cam", frame)[0] > 0
    assert unsuppressed[in_shadow].mean() > 0.5


def seg_plates(seg):
    return {cam: bg.image.astype(np.uint8) for cam, bg in seg.backgrounds_.items()}


def test_global_illumination_change(scene):
    bg, truth = scene
    seg = _plate_segmenter(bg)
    for gain in (0.65, 1.3):
        frame = render_frame(bg, truth, seed=4, shadow_at=(390, 425), gain=gain)
        mask, flags = seg.segment("cam", frame)
        assert iou(mask, truth) >= 0.93, gain
        assert flags == []
    # Without compensation a darker scene reads as shadow or foreground everywhere.
    frame = render_frame(bg, truth, seed=4, gain=1.3)
    plain = BackgroundSegmenter(compensate_illumination=False).fit_plates(seg_plates(seg))
    mask, _ = plain.segment("cam", frame)
    assert iou(mask, truth) < 0.9


def test_no_person_is_flagged_empty(scene):
    bg, _ = scene
    seg = _plate_segmenter(bg)
    frame = render_frame(bg, np.zeros((H, W), bool), seed=6, shadow_at=(300, 420))
    mask, flags = seg.segment("cam", frame)
    assert [f for f, _ in flags] == ["empty"]
    assert np.count_nonzero(mask) < 0.0005 * H * W


def test_partly_out_of_view_and_too_large(scene):
    bg, _ = scene
    seg = _plate_segmenter(bg)
    truth = person_mask(610, 100)  # the right arm and leg leave the image
    mask, flags = seg.segment("cam", render_frame(bg, truth, seed=8))
    assert "touches_border" in [f for f, _ in flags]
    assert iou(mask, truth) >= 0.95
    other = background_image(7).astype(np.uint8)  # the camera moved: a different scene
    _, flags = seg.segment("cam", other)
    assert "too_large" in [f for f, _ in flags]


@pytest.mark.parametrize("method", ["median", "mog2"])
def test_background_learned_from_moving_person(scene, method):
    bg, _ = scene
    frames = [(i, {"cam": render_frame(bg, person_mask(60 + 40 * i, 100), seed=10 + i)}) for i in range(14)]
    seg = BackgroundSegmenter(method=method).fit_frames(iter(frames), n_frames=14)
    truth = person_mask(330, 110, arm_up=True)
    mask, flags = seg.segment("cam", render_frame(bg, truth, seed=40, shadow_at=(420, 432)))
    assert iou(mask, truth) >= (0.95 if method == "median" else 0.9)
    assert flags == []


def test_a_background_seen_in_fewer_than_half_the_frames_is_learned_by_consensus(scene):
    """A performer who stays on one spot in most of the frames, the limbs and clothes over
    each pixel changing: the median keeps a ghost of him, the consensus the background."""
    bg, _ = scene
    rng = np.random.default_rng(7)
    frames = []
    for i in range(15):
        here = i % 5 != 0 and i % 5 != 3  # on the spot in 9 of 15 frames
        mask = person_mask(300 if here else 60 + 90 * (i % 5), 100, arm_up=i % 2 == 0)
        img = render_frame(bg, mask, seed=10 + i).astype(np.float32)
        # each frame's clothes are another colour, as folds, limbs and turns are
        img[mask] = np.clip(img[mask] * rng.uniform(0.4, 1.6, 3), 0, 255)
        frames.append((i, {"cam": img.astype(np.uint8)}))
    truth = person_mask(300, 100)
    frame = render_frame(bg, truth, seed=40)
    got = {}
    for method in ("median", "consensus"):
        seg = BackgroundSegmenter(method=method).fit_frames(iter(frames), n_frames=15)
        got[method] = iou(seg.segment("cam", frame)[0], truth)
        error = np.abs(seg.backgrounds_["cam"].image - bg)[truth].mean()
        got[method + " error"] = float(error)
    assert got["consensus"] >= 0.95, got
    assert got["median"] < got["consensus"] - 0.05, got
    assert got["consensus error"] < 3.0 < got["median error"], got


def test_the_consensus_equals_the_median_where_the_background_is_the_majority():
    from pipeline.capture.background_consensus import consensus_background

    rng = np.random.default_rng(3)
    bg = background_image(4)[:120, :160]
    images = [np.clip(bg + rng.normal(0, 3, bg.shape), 0, 255).astype(np.uint8) for _ in range(9)]
    images[2][20:60, 30:50] = (200, 30, 30)  # a passer-by in two of nine frames
    images[6][40:80, 40:70] = (30, 200, 30)
    background, noise = consensus_background(images, noise=3.0)
    median = np.median(np.stack(images), axis=0)
    # only a rank apart where a noise outlier falls outside the group
    assert np.abs(background - median).mean() < 0.3 and np.abs(background - median).max() < 10.0
    assert np.abs(background - bg).mean() < 1.5
    assert 1.0 < float(np.median(noise)) < 4.5
    # fewer than three frames: the plain median, and no noise from so few
    background, noise = consensus_background(images[:2], noise=3.0)
    assert noise is None and np.allclose(background, np.median(np.stack(images[:2]), axis=0))


def test_cleanup_components_and_holes():
    seg = BackgroundSegmenter(open_size=0, close_size=0, hole_fraction=0.05)
    fg = np.zeros((200, 200), bool)
    fg[40:160, 60:140] = True  # body
    fg[100:104, 100:104] = False  # a small hole (missed pixels): filled
    fg[60:100, 70:90] = False  # a large hole (a real gap): kept
    fg[10:14, 10:14] = True  # a speck: dropped
    fg[40:150, 150:165] = True  # an arm separated by a gap: kept (> keep_fraction)
    mask = seg.clean(fg)
    assert mask[101, 101] == 255 and mask[80, 80] == 0
    assert mask[12, 12] == 0 and mask[100, 155] == 255
    assert seg.clean(np.zeros((50, 50), bool)).max() == 0


def test_segment_frame_records_flags(scene):
    bg, truth = scene
    seg = BackgroundSegmenter().fit_plates({"a": bg.astype(np.uint8), "b": bg.astype(np.uint8)})
    q = QualityRecord()
    masks = seg.segment_frame(
        5, {"a": render_frame(bg, truth, 1), "b": render_frame(bg, np.zeros((H, W), bool), 1), "c": None}, q
    )
    assert masks["c"] is None and masks["a"].max() == 255
    assert q.camera_flags(5, "b") == ["empty"] and q.camera_flags(5, "a") == []
    with pytest.raises(PipelineError, match="'z'"):
        seg.segment("z", bg)
    with pytest.raises(PipelineError, match="fit it first"):
        BackgroundSegmenter().segment("a", bg)


def test_mask_flags_for_ready_made_masks():
    m = np.zeros((100, 100), np.uint8)
    assert [f for f, _ in mask_flags(m)] == ["empty"]
    m[:, :] = 255
    assert {f for f, _ in mask_flags(m)} == {"too_large", "touches_border"}
    m[:] = 0
    m[20:80, 30:60] = 255
    assert mask_flags(m) == []


def test_silhouette_stream_for_each_input_kind(tmp_path, scene):
    from pipeline.cameras.camera import Camera
    from pipeline.capture.footage import open_image_folders
    from pipeline.capture.segmentation import silhouette_stream

    bg, _ = scene
    K = [[500.0, 0, W / 2 - 0.5], [0, 500.0, H / 2 - 0.5], [0, 0, 1]]
    cams = [Camera(n, (W, H), K, np.zeros(4), np.eye(3), [0, 0, 4.0]) for n in ("a", "b")]
    truths = {}
    for f in range(8):
        truth = person_mask(80 + 60 * f, 100)
        truths[f] = truth
        for cam in ("a", "b"):
            (tmp_path / "img" / cam).mkdir(parents=True, exist_ok=True)
            (tmp_path / "msk" / cam).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(tmp_path / "img" / cam / f"{f:03d}.png"), render_frame(bg, truth, f))
            cv2.imwrite(str(tmp_path / "msk" / cam / f"{f:03d}.png"), truth.astype(np.uint8) * 255)
    (tmp_path / "img" / "b" / "005.png").unlink()

    footage = open_image_folders(cams, tmp_path / "img")
    with pytest.raises(PipelineError, match="needs a background"):
        list(silhouette_stream(footage))
    out = dict(silhouette_stream(footage, background_frames=8))
    assert sorted(out) == list(range(8))
    assert out[5]["b"] is None and footage.quality.has(5, "b", "missing")
    assert np.mean([iou(out[f]["a"], truths[f]) for f in range(8)]) >= 0.95
    plates = {"a": bg.astype(np.uint8), "b": bg.astype(np.uint8)}
    out = dict(silhouette_stream(footage, plates=plates))
    assert min(iou(out[f]["a"], truths[f]) for f in range(8)) >= 0.95

    masks = open_image_folders(cams, tmp_path / "msk", kind="masks")
    out = dict(silhouette_stream(masks))
    assert iou(out[3]["b"], truths[3]) == 1.0
    assert masks.quality.counts() == {}


def _rig_views():
    from support.scenes import actor_on_floor, random_rig

    from pipeline.render.raster import RasterRenderer

    cams = random_rig(11, n=4, sizes=((160, 200),), focal=(0.9, 1.1))
    verts, faces = actor_on_floor("male", turn_deg=40)
    masks = RasterRenderer(cams).render(verts, faces)
    return cams, {c.name: (m > 0).astype(np.uint8) * 255 for c, m in zip(cams, masks)}


def test_visual_hull_drops_a_one_view_bystander_and_flags_a_failed_view():
    from pipeline.capture.visual_hull import VisualHull

    cams, truth = _rig_views()
    hull = VisualHull(cams, voxel=0.03)
    noisy = {n: m.copy() for n, m in truth.items()}
    first = cams[0].name
    noisy[first][5:35, 5:25] = 255  # a bystander (or a flicker) only this camera sees
    cut, failed = hull.consistent(noisy)
    assert failed == {}
    assert iou(noisy[first], truth[first]) < 0.8  # the blob matters
    for name in truth:
        assert iou(cut[name], truth[name]) >= 0.95, name
    assert cut[first][5:35, 5:25].max() == 0
    # One camera's segmentation lost the person: flagged, and it gets the hull's projection
    # (fatter than the silhouette, but in the right place).
    lost = dict(truth)
    lost[cams[1].name] = np.zeros_like(truth[cams[1].name])
    cut, failed = hull.consistent(lost)
    assert list(failed) == [cams[1].name]
    got = cut[cams[1].name] > 0
    assert (got & (truth[cams[1].name] > 0)).sum() >= 0.95 * (truth[cams[1].name] > 0).sum()
    assert iou(cut[cams[2].name], truth[cams[2].name]) >= 0.95
    # Without the tolerance the lost view empties every other view too.
    strict = VisualHull(cams, voxel=0.03, tolerance=0)
    assert not strict.carve(lost).any()


def test_a_bystander_where_two_other_views_cones_cross_is_dropped_and_a_part_one_view_missed_is_kept():
    """A second person beside the performer in one view only, where two other views' cones
    of the performer cross (a phantom the fourth view cannot see, so cannot refute): the
    votes alone keep her, corroboration drops her; legs one view lost stay in the others."""
    from pipeline.capture.visual_hull import VisualHull

    cams, truth = _rig_views()
    first = cams[0].name
    person = truth[first] > 0
    xs = np.nonzero(person)[1]
    bystander = np.roll(person, int(1.6 * np.ptp(xs)), axis=1) & ~person
    seen = {n: m.copy() for n, m in truth.items()}
    seen[first][bystander] = 255
    votes = VisualHull(cams, voxel=0.03, corroborate=False).consistent(seen)[0]
    assert (votes[first][bystander] > 0).mean() > 0.5  # the case this is about
    cut, failed = VisualHull(cams, voxel=0.03).consistent(seen)
    assert failed == {}
    assert (cut[first][bystander] > 0).mean() < 0.02
    for name in truth:
        assert iou(cut[name], truth[name]) >= 0.95, name
    lost = {n: m.copy() for n, m in truth.items()}
    rows = np.nonzero(truth[cams[1].name].any(axis=1))[0]
    lost[cams[1].name][int(rows[0] + 0.6 * np.ptp(rows)) :] = 0
    cut, failed = VisualHull(cams, voxel=0.03).consistent(lost)
    assert failed == {}
    for name in (cams[0].name, cams[2].name, cams[3].name):
        assert iou(cut[name], truth[name]) >= 0.95, name


def test_grabcut_refinement_beats_the_plain_difference_on_colour_close_clothes(scene):
    _, truth = scene
    bg = background_image(3)
    # A block close to the clothes' blue under the legs, sensor noise and JPEG.
    bg[300:480, 200:420] = (95.0, 110.0, 150.0)
    frame = render_frame(bg, truth, seed=2, noise=4.0)
    ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 80])
    frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    plate = np.clip(bg + np.random.default_rng(5).normal(0, 4, bg.shape), 0, 255).astype(np.uint8)
    refined = BackgroundSegmenter().fit_plates({"cam": plate})
    plain = BackgroundSegmenter(refine=None).fit_plates({"cam": plate})
    a = iou(refined.segment("cam", frame)[0], truth)
    b = iou(plain.segment("cam", frame)[0], truth)
    # The shadow test keeps the clothes over the block (see the dark-cloth test below), so
    # what is left to the refinement is the boundary: JPEG ringing and the close colours.
    assert a >= 0.95 and a > b + 0.01, (a, b)


def _coins(seed, rng):
    """A dark grey ground strewn with bright discs, drawn from ``rng``."""
    ground = grain(seed, (50.0, 50.0, 50.0))
    for _ in range(14):
        centre = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        cv2.circle(ground, centre, int(rng.integers(30, 55)), (190.0, 190.0, 190.0), -1)
    return ground


@pytest.mark.parametrize("seed", [50, 60])
def test_dark_trousers_over_a_dark_ground_are_kept_where_grabcut_cuts_them(seed):
    # A dark grey ground strewn with bright discs (coins), a light shirt, trousers a navy a
    # few grey levels from the ground; sensor noise and JPEG on frame and plate. GrabCut's
    # colour models put the trousers with the ground; the cleaned mask, its boundary
    # matted, keeps them.
    rng = np.random.default_rng(seed)
    ground = _coins(seed, rng)
    truth = person_mask(300, 100)
    legs, frame = _dark_legs_frame(seed, rng, ground, truth, trousers=(62.0, 40.0, 44.0))
    plate = {"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))}

    # without the growth from the plate, which would hand GrabCut the legs as well
    matted = BackgroundSegmenter(grow_threshold=None).fit_plates(plate).segment("cam", frame)[0] > 0
    grabcut = BackgroundSegmenter(matte=False, grow_threshold=None).fit_plates(plate).segment("cam", frame)[0] > 0
    plain = BackgroundSegmenter(refine=None, grow_threshold=None).fit_plates(plate).segment("cam", frame)[0] > 0
    assert iou(matted, truth) >= 0.93 and matted[legs].mean() >= 0.88
    assert grabcut[legs].mean() < matted[legs].mean() - 0.05
    # and the halo still goes: better than the cleaned difference alone
    assert iou(matted, truth) > iou(plain, truth) + 0.01


def test_the_matte_decides_the_pixels_grabcut_removed_not_only_the_boundary():
    # The cleanup's closing fills the gap between an arm and the trunk; GrabCut opens it
    # again. Joining the matted mask back must not close it: the pixels GrabCut removed
    # are decided as mixtures wherever they lie, and the person's own pixels among them stay.
    rng = np.random.default_rng(5)
    ground = grain(5, (120.0, 140.0, 110.0))
    person = np.zeros((H, W), bool)
    person[100:400, 250:400] = True
    gap = np.zeros((H, W), bool)
    gap[150:350, 318:322] = True  # deep inside the mask, far beyond its boundary band
    frame = ground.copy()
    frame[person & ~gap] = grain(6, (60.0, 70.0, 160.0))[person & ~gap]
    frame = _jpeg(frame + rng.normal(0, 4, frame.shape))
    seg = BackgroundSegmenter().fit_plates({"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))})
    mask = person.astype(np.uint8) * 255  # the cleaned mask, the gap closed
    removed = gap.copy()
    removed[200:300, 280:300] = True  # GrabCut also took some of the person: those stay
    alone = seg.matte_edges("cam", frame, mask) > 0
    decided = seg.matte_edges("cam", frame, mask, also=removed) > 0
    assert alone[gap].all()  # beyond the band nothing is decided
    assert decided[gap].mean() < 0.1 and decided[200:300, 280:300].mean() > 0.95
    assert np.array_equal(decided[~removed], alone[~removed])


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_a_gap_grabcut_adds_between_an_arm_and_the_trunk_stays_open(seed):
    # Dark clothes over a dark ground, an arm 8 px beside the trunk: GrabCut's colour
    # models take the ground in the gap for the clothes beside it and add it. Its additions
    # beyond the cleaned mask are decided as mixtures against the person's colour there.
    rng = np.random.default_rng(seed)
    ground = _coins(seed, rng)
    person = np.zeros((H, W), bool)
    person[100:400, 250:330] = True  # the trunk
    person[110:330, 338:360] = True  # an arm
    person[100:112, 330:360] = True  # the shoulder joining them
    gap = np.zeros((H, W), bool)
    gap[112:330, 330:338] = True
    frame = ground.copy()
    frame[person] = grain(seed + 1, (70.0, 45.0, 40.0))[person]
    frame = _jpeg(frame + rng.normal(0, 4, frame.shape))
    plate = {"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))}
    decided = BackgroundSegmenter().fit_plates(plate).segment("cam", frame)[0] > 0
    grabcut = BackgroundSegmenter(matte=False).fit_plates(plate).segment("cam", frame)[0] > 0
    assert grabcut[gap].mean() > 0.9  # the trap is real
    assert decided[gap].mean() < 0.5
    assert iou(decided, person) > iou(grabcut, person) + 0.02


def _dark_legs_frame(seed, rng, ground, truth, trousers=(58.0, 44.0, 48.0)):
    """A frame of ``truth`` over ``ground`` in a light shirt and dark trousers a few grey
    levels from the coins' ground (rows from 270 down), with noise and JPEG; and the legs."""
    legs = truth.copy()
    legs[:270] = False
    frame = ground.copy()
    frame[truth & ~legs] = grain(seed + 1, (150.0, 90.0, 60.0))[truth & ~legs]
    frame[legs] = grain(seed + 2, trousers)[legs]
    return legs, _jpeg(frame + rng.normal(0, 4, frame.shape))


@pytest.mark.parametrize("seed", [50, 60, 70])
def test_legs_within_the_noise_of_the_plate_are_grown_from_the_person(seed):
    # Trousers 4-8 grey levels from the ground, under noise σ = 4 and JPEG: most of a leg
    # scores under the threshold pixel by pixel, but it is one piece of weak difference
    # joined to the person. Hysteresis from the cleaned mask keeps it; the noise around
    # (weak differences not joined to the person) stays out.
    rng = np.random.default_rng(seed)
    truth = person_mask(300, 100)
    ground = _coins(seed, rng)
    legs, frame = _dark_legs_frame(seed, rng, ground, truth)
    plate = {"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))}
    grown = BackgroundSegmenter().fit_plates(plate).segment("cam", frame)[0] > 0
    strict = BackgroundSegmenter(grow_threshold=None).fit_plates(plate).segment("cam", frame)[0] > 0
    assert iou(grown, truth) >= 0.92 and grown[legs].mean() >= 0.83
    assert strict[legs].mean() < grown[legs].mean() - 0.1
    assert (grown & ~truth).sum() < 0.05 * truth.sum()


@pytest.mark.parametrize("case", ["learned background", "no refinement"])
def test_the_growth_is_used_only_against_a_plate_and_before_the_refinement(case):
    # A learned background is wrong where the performer stood longest, and a mask whose
    # boundary is not refined keeps the halo the growth takes: in neither is it grown.
    rng = np.random.default_rng(80)
    ground = _coins(80, rng)
    truth = person_mask(330, 110)
    options = {"refine": None} if case == "no refinement" else {}
    frames = []
    for i in range(12):
        noisy = _jpeg(ground + rng.normal(0, 4, ground.shape))
        mask = person_mask(80 + 40 * i, 100)
        noisy[mask] = _jpeg(grain(81, (58.0, 44.0, 48.0)) + rng.normal(0, 4, ground.shape))[mask]
        frames.append((i, {"cam": noisy}))
    _, frame = _dark_legs_frame(80, rng, ground, truth)
    plate = {"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))}
    masks = []
    for grow in (0.7, None):
        seg = BackgroundSegmenter(grow_threshold=grow, **options)
        if case == "learned background":
            seg.fit_frames(iter(frames), n_frames=12)
        else:
            seg.fit_plates(plate)
        masks.append(seg.segment("cam", frame)[0])
    assert np.array_equal(masks[0], masks[1])
    assert iou(masks[0], truth) > 0.5  # a real segmentation, not two empty masks


def test_a_frame_segments_the_same_whatever_was_segmented_before_it():
    # GrabCut's k-means start draws on OpenCV's generator, whose state moves on with every
    # call; a mask must not depend on the frames before it (nor on a caller's own draws).
    rng = np.random.default_rng(7)
    ground = _coins(7, rng)
    plate = {"cam": _jpeg(ground + rng.normal(0, 4, ground.shape))}
    frames = []
    for x in (80, 100, 120):
        truth = person_mask(300, x)
        frame = ground.copy()
        frame[truth] = grain(x, (62.0, 40.0, 44.0))[truth]
        frames.append(_jpeg(frame + rng.normal(0, 4, frame.shape)))
    first = BackgroundSegmenter().fit_plates(plate).segment("cam", frames[2])[0]
    seg = BackgroundSegmenter().fit_plates(plate)
    for frame in frames:
        seg.segment("cam", frame)
    cv2.setRNGSeed(12345)
    cv2.randu(np.zeros((8, 8)), 0, 1)
    assert np.array_equal(seg.segment("cam", frames[2])[0], first)


def test_background_from_the_whole_take_and_multi_view_stream(tmp_path, capsys):
    from pipeline.capture.footage import open_image_folders
    from pipeline.capture.segmentation import silhouette_stream

    cams, truth = _rig_views()
    rng = np.random.default_rng(0)
    backgrounds = {c.name: cv2.resize(background_image(20 + i), (c.width, c.height)) for i, c in enumerate(cams)}
    for c in cams:
        (tmp_path / c.name).mkdir()
        for f in range(6):
            img = backgrounds[c.name].copy()
            m = np.roll(truth[c.name], (f - 3) * 12, axis=1) > 0  # the person moves sideways
            img[m] = (60, 90, 170)
            img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
            cv2.imwrite(str(tmp_path / c.name / f"{f:03d}.png"), img)
    footage = open_image_folders(cams, tmp_path)
    out = dict(silhouette_stream(footage, whole_take=True))
    assert "learning the background 6/6 frames" in capsys.readouterr().err  # the decoding says how far it is
    m = np.roll(truth[cams[0].name], 0, axis=1)
    assert iou(out[3][cams[0].name], m) >= 0.9
    # The shifted person is not consistent across views: the hull flags or cuts it, but
    # frame 3 (unshifted) stays whole.
    out = dict(silhouette_stream(footage, whole_take=True, multi_view=True))
    assert iou(out[3][cams[0].name], m) >= 0.9
    assert not footage.quality.has(3, cams[0].name, "segmentation_failed")
