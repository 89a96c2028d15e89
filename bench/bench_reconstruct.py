"""Scan → mesh on the bundled actors: time, accuracy and closedness of the RBF surface.

For each actor: simulate a front + back laser scan (about 10^5 points, 2 mm range noise,
0.1 % outliers), reconstruct with the default settings, and measure the mean distance
from the result to the true surface and from the true surface to the result (exact
point-to-triangle distances from area-uniform samples), plus the edge-count watertight
test. Targets: ≤ 90 s, both distances ≤ 5 mm, watertight.

    .venv/bin/python bench/bench_reconstruct.py [--actors male,female] [--points 100000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pipeline.scan.pointcloud import read_mesh
from pipeline.scan.rbf_surface import is_watertight, reconstruct_mesh
from pipeline.scan.scan_simulator import simulate_scan

REPO = Path(__file__).resolve().parents[1]


def sample_surface(vertices, faces, n, rng):
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    pick = rng.choice(len(faces), n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[pick]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def closest_on_triangles(p, a, b, c):
    """Closest points on triangles (a, b, c) to points p, all (n, 3) (Ericson, RTCD 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        out = a + ab * v[:, None] + ac * w[:, None]
        # edge regions
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = a[m] + t_ab[m, None] * ab[m]
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = a[m] + t_ac[m, None] * ac[m]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[m] = b[m] + t_bc[m, None] * (c[m] - b[m])
    # vertex regions
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


def point_mesh_distance(points, vertices, faces, candidates=24):
    """Distance from each point to a triangle mesh (nearest of the closest triangles)."""
    tri = vertices[faces]
    centroids = tri.mean(axis=1)
    _, idx = cKDTree(centroids).query(points, candidates, workers=-1)
    best = np.full(len(points), np.inf)
    for j in range(candidates):
        t = tri[idx[:, j]]
        q = closest_on_triangles(points, t[:, 0], t[:, 1], t[:, 2])
        best = np.fmin(best, np.linalg.norm(points - q, axis=1))  # degenerate triangles give NaN
    return best


def run(actor: str, n_points: int, samples: int, seed: int):
    vertices, faces = read_mesh(REPO / "assets" / "actors" / f"{actor}.obj")
    scan = simulate_scan(
        vertices, faces, views="front,back", n_points=n_points, noise_mm=2.0, outliers=0.001, seed=seed
    )
    print(
        f"== {actor}: simulated front+back scan, {len(scan.points)} points ({scan.n_outliers} outliers), 2 mm noise",
        flush=True,
    )
    start = time.perf_counter()
    out_v, out_f = reconstruct_mesh(scan.points, verbose=True)
    elapsed = time.perf_counter() - start
    rng = np.random.default_rng(seed)
    to_truth = point_mesh_distance(sample_surface(out_v, out_f, samples, rng), vertices, faces)
    to_result = point_mesh_distance(sample_surface(vertices, faces, samples, rng), out_v, out_f)
    watertight = is_watertight(out_f)
    ok = elapsed <= 90 and to_truth.mean() <= 5e-3 and to_result.mean() <= 5e-3 and watertight
    print(
        f"{actor}: time {elapsed:.1f} s | result->truth mean {to_truth.mean() * 1e3:.2f} mm "
        f"(p95 {np.percentile(to_truth, 95) * 1e3:.2f}, max {to_truth.max() * 1e3:.1f}) | "
        f"truth->result mean {to_result.mean() * 1e3:.2f} mm "
        f"(p95 {np.percentile(to_result, 95) * 1e3:.2f}, max {to_result.max() * 1e3:.1f}) | "
        f"watertight {watertight} | {len(out_v)} vertices | "
        f"{'meets' if ok else 'MISSES'} targets (<=90 s, <=5 mm, watertight)",
        flush=True,
    )
    return ok


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actors", default="male,female")
    parser.add_argument("--points", type=int, default=100_000)
    parser.add_argument("--samples", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    results = [run(a.strip(), args.points, args.samples, args.seed) for a in args.actors.split(",")]
    return 0 if all(results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
