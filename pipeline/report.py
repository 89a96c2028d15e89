"""The capture report: figures (PNG) and one HTML page that shows them with the numbers."""

from __future__ import annotations

import html
import json
from pathlib import Path

import cv2
import numpy as np

from .core import asf_to_world, write_text_atomic
from .motion import MAJOR_BONES, forward_kinematics


def _pyplot():
    # deferred: matplotlib loads slowly and only the report's figures need it
    import matplotlib

    matplotlib.use("Agg")
    # deferred: matplotlib loads slowly and only the report's figures need it
    import matplotlib.pyplot as plt

    return plt


def per_bone_figure(evaluation: dict, path, title="Per-bone error") -> Path:
    plt = _pyplot()
    bones = list(evaluation["per_bone"])
    values = [evaluation["per_bone"][b]["bone_axis_deg"] for b in bones]
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.bar(range(len(bones)), values, color="#4477aa")
    ax.set_xticks(range(len(bones)), bones, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("bone-axis error (deg)")
    ax.set_title(f"{title}: mean {evaluation['bone_axis_deg']:.1f} deg, MPJPE {evaluation['mpjpe_mm']:.0f} mm")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def trajectory_figure(truth_skel, truth, est_skel, estimate, path, bones=("lhumerus", "rfemur", "ltibia")) -> Path:
    """World bone-axis components over time, true against estimated (the report's Fig. 19)."""
    plt = _pyplot()
    pt, pe = forward_kinematics(truth_skel, truth), forward_kinematics(est_skel, estimate)
    dt, de = pt.directions(), pe.directions()
    fig, axes = plt.subplots(len(bones), 1, figsize=(9, 2.3 * len(bones)), sharex=True)
    for ax, bone in zip(np.atleast_1d(axes), bones):
        for k, (label, colour) in enumerate((("x", "#cc3311"), ("y", "#009988"), ("z", "#0077bb"))):
            ax.plot(truth.frame_ids, dt[:, pt.index(bone), k], color=colour, lw=1.5, label=f"true {label}")
            ax.plot(
                estimate.frame_ids, de[:, pe.index(bone), k], color=colour, lw=1, ls="--", label=f"estimated {label}"
            )
        ax.set_ylabel(bone)
        ax.set_ylim(-1.05, 1.05)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(ncol=6, fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("frame")
    fig.suptitle("Bone axis (unit vector, ASF axes): true (solid) and estimated (dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def manifold_figure(estimator, path, colour=None) -> Path | None:
    """The first coordinates of the common embedding: image nodes and pose-only nodes."""
    embedding = getattr(estimator, "embedding_", None)
    if embedding is None or embedding.shape[1] < 2:
        return None
    plt = _pyplot()
    images = np.zeros(len(embedding), bool)
    images[np.asarray(estimator.image_nodes_)] = True
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for ax, (a, b) in zip(axes, ((0, 1), (1, 2) if embedding.shape[1] > 2 else (0, 1))):
        ax.scatter(embedding[~images, a], embedding[~images, b], s=3, c="#bbbbbb", label="pose only (E_syn)")
        ax.scatter(
            embedding[images, a],
            embedding[images, b],
            s=4,
            c=colour if colour is not None else "#4477aa",
            cmap="viridis",
            label="image + pose",
        )
        ax.set_xlabel(f"y{a + 1}")
        ax.set_ylabel(f"y{b + 1}")
    axes[0].legend(fontsize=7, markerscale=3)
    fig.suptitle("Common manifold of silhouettes and poses")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def overlay_frames(images_by_camera, cameras, skeleton, motion, offsets, rows, path, truth=None) -> Path:
    """A few frames: the footage with the estimated (and true) skeleton drawn over it."""
    pose = forward_kinematics(skeleton, motion)
    starts = asf_to_world(pose.starts) + offsets[:, None, :]
    ends = asf_to_world(pose.ends) + offsets[:, None, :]
    if truth is not None:
        tskel, tmotion, toffsets = truth
        tp = forward_kinematics(tskel, tmotion)
        tstarts = asf_to_world(tp.starts) + toffsets[:, None, :]
        tends = asf_to_world(tp.ends) + toffsets[:, None, :]
    tiles = []
    for row in rows:
        views = []
        for c, cam in enumerate(cameras):
            image = cv2.cvtColor(images_by_camera[c][row], cv2.COLOR_RGB2BGR)
            scale = 3 if image.shape[0] < 400 else 1
            image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

            def draw(s, e, colour, width):
                a = cam.project(s) * scale
                b = cam.project(e) * scale
                for p, q in zip(a, b):
                    if np.all(np.isfinite(p)) and np.all(np.isfinite(q)):
                        cv2.line(image, tuple(int(v) for v in p), tuple(int(v) for v in q), colour, width, cv2.LINE_AA)

            if truth is not None:
                draw(tstarts[row], tends[row], (80, 200, 80), 1)
            draw(starts[row], ends[row], (40, 40, 230), 2)
            views.append(image)
        tiles.append(np.concatenate(views, axis=1))
    width = max(t.shape[1] for t in tiles)
    tiles = [np.pad(t, ((0, 0), (0, width - t.shape[1]), (0, 0))) for t in tiles]
    cv2.imwrite(str(path), np.concatenate(tiles, axis=0))
    return Path(path)


def write_html(path, title: str, sections: list[tuple[str, str, list[str]]], tables: dict[str, list[dict]]) -> Path:
    """``sections``: (heading, paragraph, [image file names]); ``tables``: name → rows."""
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
        "img{max-width:100%;border:1px solid #eee;margin:4px 0}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for name, rows in tables.items():
        if not rows:
            continue
        cols = list(rows[0])
        parts.append(
            f"<h2>{html.escape(name)}</h2><table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols) + "</tr>"
        )
        for row in rows:
            cells = []
            for c in cols:
                v = row[c]
                cells.append(f"<td>{v:.2f}</td>" if isinstance(v, float) else f"<td>{html.escape(str(v))}</td>")
            parts.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("</table>")
    for heading, text, images in sections:
        parts.append(f"<h2>{html.escape(heading)}</h2><p>{html.escape(text)}</p>")
        parts.extend(f"<img src='{html.escape(img)}' alt='{html.escape(img)}'>" for img in images)
    parts.append("</body></html>")
    write_text_atomic(path, "\n".join(parts) + "\n")
    return Path(path)


def error_table(rows: list[dict]) -> str:
    """A plain-text table for the terminal."""
    if not rows:
        return ""
    cols = list(rows[0])
    widths = [max(len(c), *(len(f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c])) for r in rows)) for c in cols]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths))]
    for r in rows:
        lines.append(
            "  ".join((f"{r[c]:.2f}" if isinstance(r[c], float) else str(r[c])).ljust(w) for c, w in zip(cols, widths))
        )
    return "\n".join(lines)


def dump_json(path, value) -> None:
    write_text_atomic(path, json.dumps(value, indent=2) + "\n")


__all__ = [
    "per_bone_figure",
    "trajectory_figure",
    "manifold_figure",
    "overlay_frames",
    "write_html",
    "error_table",
    "dump_json",
    "MAJOR_BONES",
]


def markdown_error_table(rows: list[dict]) -> str:
    """The demo's ``errors.json`` rows as a Markdown table (the README shows it)."""
    lines = ["| estimate | frames | bone-axis error | p90 | MPJPE |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['estimate']} | {r['frames']} | {r['bone_axis_deg']:.2f}° | {r['p90_deg']:.1f}° "
            f"| {r['mpjpe_mm']:.1f} mm |"
        )
    return "\n".join(lines)
