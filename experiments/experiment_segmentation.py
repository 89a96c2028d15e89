"""Segmentation of colour footage over real photographs: IoU per camera of each method,
with clean plates, without a plate, and without a plate with a bystander in one view.

Takes (see experiments/segmentation_scenes.py): a skinned actor walking a small loop, four
cameras of the bundled rig at 1/4 scale (272x480), each over another skimage photograph,
sensor noise σ=4 and JPEG quality 80; the plates are the photographs with their own noise
and JPEG. Take A's photographs include colour-close regions (rocket: dark blue-grey sky
like the shirt and trousers; gravel: grey like the trousers; coffee: browns like skin).

Methods:
- ``plate_basic``: the plate subtraction of the first version (fixed noise model, no edge
  refinement, Horprasert shadows);
- ``plate_colourshadow_nogroup``: per-frame adaptive noise + GrabCut edge refinement, shadows
  by brightness and chroma alone (Horprasert), pieces sized one by one: the default before
  2026-12-18, bit for bit;
- ``plate``: the default now: a shadow-like pixel is shadow only where the frame is the
  plate dimmed by a smooth ratio (it keeps the plate's texture), and pieces of the mask a few
  pixels apart are sized together; ``_colourshadow``: without the texture test;
  ``_nogroup``: without the grouping; ``_noshadow``: without shadow suppression;
  ``_norefine``: without the GrabCut refinement (the cleaned difference); ``_nomatte``:
  GrabCut's result alone, not joined by the cleaned mask with its boundary matted;
  ``_nogrow``: the difference not grown by hysteresis from the cleaned mask;
- ``plate+hull``: then cut to the multi-view visual hull (pipeline.capture.visual_hull);
- ``take_median``: no plate, per-pixel median over frames spread across the take (+ the
  same refinement; the same suffixes as ``plate``); ``take_consensus``: the colour most of
  those frames agree on instead (pipeline.capture.background_consensus, the default);
  ``+hull``: then the hull (pipeline.capture.visual_hull, the default: tolerance 1, a
  voxel not every view has inside kept only where every view that has it inside needs it
  to explain its mask),
  ``+hullvotes``: the tolerance alone, ``+hull0``: a strict hull (every view must agree);
- ``mediapipe_pose`` / ``mediapipe_selfie``: the learned segmenters of mediapipe 0.10.14
  (only when it is installed), on the full frame; ``+hull`` likewise.

    python experiments/experiment_segmentation.py [--takes A B C] [--cases ...] [--methods ...]

Takes C and D (other photographs) are held out: not looked at while choosing the method.

Results: out/bench/segmentation.json and a markdown table on stdout.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from experiments.experiment_common import markdown_table, write_results  # noqa: E402
from experiments.segmentation_scenes import make_take  # noqa: E402
from pipeline.capture.segmentation import BackgroundSegmenter, iou  # noqa: E402
from pipeline.capture.visual_hull import VisualHull  # noqa: E402

CASES = {
    "plate": {"bystander": None, "plate": True},
    "no plate": {"bystander": None, "plate": False},
    "no plate, bystander in cam 2": {"bystander": 1, "plate": False},
}
METHODS = {
    "plate": [
        "plate_basic",
        "plate_colourshadow_nogroup",
        "plate",
        "plate_colourshadow",
        "plate_nogroup",
        "plate_noshadow",
        "plate_norefine",
        "plate+hull",
    ],
    "no plate": [
        "take_median_colourshadow_nogroup",
        "take_median",
        "take_median+hull",
        "take_median_noshadow",
        "take_median_noshadow+hull",
        "mediapipe_pose",
        "mediapipe_pose+hull",
        "mediapipe_selfie",
    ],
}


def segment_all(segmenter, take):
    C = len(take["cameras"])
    return [[segmenter.segment(c, f)[0] for f in take["frames"][c]] for c in range(C)]


def learned_background(take, **options):
    C = len(take["cameras"])
    n = len(take["frames"][0])
    seg = BackgroundSegmenter(**options)
    step = max(1, n // seg.max_samples)
    frames = [(i, {c: take["frames"][c][i] for c in range(C)}) for i in range(0, n, step)]
    return seg.fit_frames(iter(frames), len(frames))


def mediapipe_masks(take, kind):
    try:
        import mediapipe as mp  # deferred: optional, measured only when installed
    except ImportError:
        return None
    out = []
    for frames in take["frames"]:
        if kind == "pose":
            model = mp.solutions.pose.Pose(static_image_mode=False, enable_segmentation=True, model_complexity=1)
        else:
            model = mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=0)
        masks = []
        for f in frames:
            r = model.process(np.ascontiguousarray(f[..., ::-1]))
            m = r.segmentation_mask
            masks.append(np.zeros(f.shape[:2], np.uint8) if m is None else (m > 0.5).astype(np.uint8) * 255)
        out.append(masks)
    return out


def with_hull(take, masks, **options):
    hull = VisualHull(take["cameras"], **options)
    C = len(take["cameras"])
    out = [[] for _ in range(C)]
    failed = np.zeros((C, len(masks[0])), bool)
    for f in range(len(masks[0])):
        cut, bad = hull.consistent({take["cameras"][c].name: masks[c][f] for c in range(C)})
        for c in range(C):
            out[c].append(cut[take["cameras"][c].name])
            failed[c, f] = take["cameras"][c].name in bad
    return out, failed


def variant_options(method, variants):
    """BackgroundSegmenter options of a method name's suffixes (``plate_noshadow``...)."""
    unknown = set(variants) - {"colourshadow", "nogroup", "noshadow", "norefine", "nomatte", "nogrow"}
    if unknown:
        raise SystemExit(f"unknown method {method}")
    return {
        "shadow_suppression": "noshadow" not in variants,
        "shadow_texture": "colourshadow" not in variants,
        "group_size": 0.0 if "nogroup" in variants else BackgroundSegmenter().group_size,
        "refine": None if "norefine" in variants else "grabcut",
        "matte": "nomatte" not in variants,
        "grow_threshold": None if "nogrow" in variants else BackgroundSegmenter().grow_threshold,
    }


def run(method, take):
    base = method.split("+")[0]
    if base == "plate_basic":
        seg = BackgroundSegmenter(adaptive_noise=False, refine=None, shadow_texture=False, group_size=0.0)
        seg.fit_plates(dict(enumerate(take["plates"])))
        masks = segment_all(seg, take)
    elif base.startswith("plate"):
        seg = BackgroundSegmenter(**variant_options(method, base.split("_")[1:]))
        masks = segment_all(seg.fit_plates(dict(enumerate(take["plates"]))), take)
    elif base.startswith(("take_median", "take_consensus")):
        options = variant_options(method, base.split("_")[2:])
        learned = learned_background(take, method=base.split("_")[1], **options)
        masks = segment_all(learned, take)
    elif base.startswith("mediapipe_"):
        masks = mediapipe_masks(take, base.split("_")[1])
        if masks is None:
            return None, None
    else:
        raise SystemExit(f"unknown method {method}")
    failed = None
    hull = method.partition("+")[2]
    if hull:
        # the segmenters index cameras by position; the hull by name
        options = {"hull": {}, "hull0": {"tolerance": 0}, "hullvotes": {"corroborate": False}}[hull]
        masks, failed = with_hull(take, masks, **options)
    return masks, failed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--takes", nargs="+", default=["A", "B"])
    parser.add_argument("--cases", nargs="+", default=list(CASES))
    parser.add_argument("--methods", nargs="+", default=None)
    parser.add_argument("--name", default="segmentation", help="results file out/bench/NAME.json")
    args = parser.parse_args(argv)
    results = []
    rows = []
    for case in args.cases:
        spec = CASES[case]
        for name in args.takes:
            take = make_take(name, bystander_camera=spec["bystander"])
            methods = args.methods or METHODS["plate" if spec["plate"] else "no plate"]
            for method in methods:
                if spec["plate"] != method.startswith("plate"):
                    continue
                t0 = time.perf_counter()
                masks, failed = run(method, take)
                seconds = time.perf_counter() - t0
                if masks is None:
                    print(f"{method}: skipped (mediapipe not installed)", flush=True)
                    continue
                per_cam = [float(np.mean([iou(m, t) for m, t in zip(masks[c], take["truth"][c])])) for c in range(4)]
                worst = [float(np.min([iou(m, t) for m, t in zip(masks[c], take["truth"][c])])) for c in range(4)]
                n_failed = [int(failed[c].sum()) for c in range(4)] if failed is not None else None
                frames = len(take["frames"][0]) * 4
                results.append(
                    {
                        "case": case,
                        "take": name,
                        "method": method,
                        "iou": per_cam,
                        "worst": worst,
                        "flagged_failed": n_failed,
                        "ms_per_image": 1000 * seconds / frames,
                    }
                )
                row = [case, name, method] + [f"{v:.3f} ({w:.2f})" for v, w in zip(per_cam, worst)]
                row += [f"{min(per_cam):.3f}", str(n_failed or "-"), f"{1000 * seconds / frames:.0f}"]
                rows.append(row)
                print(" | ".join(row), flush=True)
    headers = ["case", "take", "method", "cam1", "cam2", "cam3", "cam4", "min", "flagged failed", "ms/image"]
    print()
    print(markdown_table(headers, rows))
    write_results(args.name, {"results": results})


if __name__ == "__main__":
    main()
