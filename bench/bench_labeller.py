"""Benchmark the NDT-RANSAC labeller against exact plane ground truth.

    .venv/bin/python bench/bench_labeller.py                       # 30 synthetic 640x480 frames + ScanNet samples
    .venv/bin/python bench/bench_labeller.py --frames 60 --json
    .venv/bin/python bench/bench_labeller.py --planes-per-frame 8-12   # frames like the issue's anchor set
    .venv/bin/python bench/bench_labeller.py --planes-per-frame 8-12 --oracles   # bounds for better splitting

Data: ``planesegnet.synth.render_scene(seed, W, H)`` frames (seeds --seed .. --seed+N-1, exact plane instances,
Kinect-like depth noise; ground-truth instances smaller than --min-plane-fraction of the image are unlabelled, as
in the issue's anchors: "planes down to 0.2 % of the image"; --planes-per-frame LO-HI keeps only the first
--frames seeds from --seed on whose ground truth has LO..HI such planes, like the anchors' "about 10 planes
per frame"; the default set has ~19), and the real ScanNet frames with PlaneNet plane
ground truth in ../shared/data/real/scannet_planenet_gt_ml3d (skipped if absent).

Methods: NDT-RANSAC (this package) with RGB (its colour stage) and on depth alone, and, where ``import open3d``
works, Open3D's detect_planar_patches and an iterative segment_plane + image connected components (optional;
Open3D is never a dependency).

Metrics (planesegnet/labelling/metrics.py): plane recall @ mask IoU 0.5 (one-to-one), SC and VOI (bits) over
ground-truth planar pixels with valid depth, median milliseconds per frame (wall clock and process CPU time)
with BLAS/OpenMP and OpenCV limited to --threads threads. Recall is also given over the "seen" planes only: those
with at least --min-plane-fraction of the image in valid depth (a black screen or a window pane the sensor
returns almost nothing for counts in the plain recall). Other jobs sharing the machine inflate the wall-clock
numbers.
"""
from __future__ import annotations

import argparse
import os
import sys


def _parse():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--frames", type=int, default=30, help="synthetic frames (default 30)")
    p.add_argument("--size", default="640x480", help="synthetic frame size WxH (default 640x480)")
    p.add_argument("--seed", type=int, default=0, help="first synthetic seed (default 0)")
    p.add_argument("--min-plane-fraction", type=float, default=0.002,
                   help="ground-truth planes smaller than this fraction of the image are unlabelled (0.002)")
    p.add_argument("--planes-per-frame", default=None, metavar="LO-HI",
                   help="only synthetic seeds whose ground truth has LO..HI planes (e.g. 8-12)")
    p.add_argument("--merge-coplanar", action="store_true",
                   help="synthetic ground truth with coplanar faces touching in the image as one plane "
                        "(planeseg synth --merge-coplanar) instead of one per face")
    p.add_argument("--threads", type=int, default=1, help="BLAS/OpenMP threads (default 1)")
    p.add_argument("--scannet", default=None, help="folder of PlaneNet .npz samples "
                   "(default ../shared/data/real/scannet_planenet_gt_ml3d)")
    p.add_argument("--no-open3d", action="store_true", help="skip the Open3D baselines even if importable")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the Markdown table")
    p.add_argument("--per-frame", action="store_true", help="also print per-frame metrics")
    p.add_argument("--oracles", action="store_true",
                   help="instead: upper bounds for better splitting, from oracles that let the synthetic ground "
                        "truth decide which of the labeller's instances to cut (bench/labeller_oracles.py)")
    return p.parse_args()


ARGS = _parse()
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # before numpy is imported
    os.environ[_var] = str(ARGS.threads)

import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(ARGS.threads)  # OpenCV has its own thread pool (the colour stage's Canny, components)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))

from planesegnet.data.rgbd import Intrinsics, open_rgbd  # noqa: E402
from planesegnet.labelling.metrics import evaluate_frame  # noqa: E402
from planesegnet.labelling.ndt_ransac import NDTRansacParams, frame_rng, segment_planes  # noqa: E402


# recall is also reported per ground-truth plane size: valid-depth area as a fraction of the image
AREA_BINS = ((0.0, 0.005), (0.005, 0.02), (0.02, 0.1), (0.1, 1.01))

# ---------------------------------------------------------------------------------------------- methods
def ndt_ransac(rgb, depth, intrinsics, name):
    return segment_planes(depth, intrinsics, NDTRansacParams(), rng=frame_rng(0, name), rgb=rgb).labels


def ndt_ransac_depth(rgb, depth, intrinsics, name):
    return segment_planes(depth, intrinsics, NDTRansacParams(), rng=frame_rng(0, name)).labels


def _o3d_cloud(o3d, depth, k):
    h, w = depth.shape
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z], 1)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    return pcd, v, u, pts


def open3d_patches(rgb, depth, k, name):
    import open3d as o3d

    pcd, v, u, pts = _o3d_cloud(o3d, depth, k)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    boxes = pcd.detect_planar_patches(normal_variance_threshold_deg=60, coplanarity_deg=75, outlier_ratio=0.75,
                                      min_plane_edge_length=0, min_num_points=0,
                                      search_param=o3d.geometry.KDTreeSearchParamKNN(knn=30))
    labels = np.zeros(depth.shape, np.int32)
    best = np.full(len(pts), np.inf)
    for i, box in enumerate(boxes, 1):
        # a patch is an oriented box whose thinnest axis is the plane normal: take the points inside it
        idx = np.asarray(box.get_point_indices_within_bounding_box(pcd.points), int)
        if not len(idx):
            continue
        R, c, ext = np.asarray(box.R), np.asarray(box.center), np.asarray(box.extent)
        n = R[:, int(np.argmin(ext))]
        dist = np.abs((pts[idx] - c) @ n)
        take = dist < best[idx]
        best[idx[take]] = dist[take]
        labels[v[idx[take]], u[idx[take]]] = i
    return labels


def open3d_iterative(rgb, depth, k, name, *, distance_m=0.02, min_points=500, max_planes=30):
    import cv2
    import open3d as o3d

    pcd, v, u, pts = _o3d_cloud(o3d, depth, k)
    labels = np.zeros(depth.shape, np.int32)
    remaining = np.arange(len(pts))
    next_id = 1
    for _ in range(max_planes):
        if len(remaining) < min_points:
            break
        sub = pcd.select_by_index(remaining.tolist())
        _, inliers = sub.segment_plane(distance_threshold=distance_m, ransac_n=3, num_iterations=500)
        inliers = remaining[np.asarray(inliers, int)]
        if len(inliers) < min_points:
            break
        mask = np.zeros(depth.shape, np.uint8)
        mask[v[inliers], u[inliers]] = 1
        n, comp = cv2.connectedComponents(mask, connectivity=8)
        for cid in range(1, n):
            sel = comp == cid
            if sel.sum() >= min_points // 5:
                labels[sel] = next_id
                next_id += 1
        remaining = np.setdiff1d(remaining, inliers, assume_unique=True)
    return labels


# ---------------------------------------------------------------------------------------------- data
def synth_frames(count, seed, width, height, min_fraction, planes_per_frame=None, merge_coplanar=False):
    """``count`` frames from seed ``seed`` on; with planes_per_frame = (lo, hi) only those whose ground truth has
    lo..hi planes (at most 50·count seeds are tried); merge_coplanar: ground truth with coplanar touching faces
    as one plane (render_scene's merge_coplanar)."""
    from planesegnet.synth import render_scene

    min_px = int(np.ceil(min_fraction * width * height))
    found, s = 0, seed
    while found < count and s < seed + (50 * count if planes_per_frame else count):
        f = render_scene(s, width, height, min_instance_pixels=min_px, merge_coplanar=merge_coplanar)
        s += 1
        if planes_per_frame and not planes_per_frame[0] <= int(f.labels.max()) <= planes_per_frame[1]:
            continue
        found += 1
        yield (f"synth_{f.seed}", f.rgb, f.depth, Intrinsics.from_any(f.intrinsics, width=width, height=height),
               f.labels)


def scannet_frames(folder):
    for frame in open_rgbd(folder, "planenet"):
        yield f"scannet_{frame.name}", frame.rgb, frame.depth, frame.intrinsics, frame.gt_labels


# ---------------------------------------------------------------------------------------------- run
def evaluate(method, frames, per_frame, min_fraction):
    recalled = total = 0
    scs, vois, wall, cpu, rows, areas, hits = [], [], [], [], [], [], []
    for name, rgb, depth, k, gt in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        pred = method(rgb, depth, k, name)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        m = evaluate_frame(gt, pred, depth)
        recalled += m["recalled"]
        total += m["gt_planes"]
        scs.append(m["sc"])
        vois.append(m["voi"])
        areas += m.pop("gt_area_fraction")
        hits += m.pop("gt_recalled")
        if per_frame:
            rows.append({"frame": name, **m, "ms": round(wall[-1] * 1e3, 1)})
    areas, hits = np.asarray(areas), np.asarray(hits, bool)
    by_area = {}
    for lo, hi in AREA_BINS:
        sel = (areas >= lo) & (areas < hi)
        by_area[f"{lo:.3f}-{hi:.3f}"] = {"gt_planes": int(sel.sum()),
                                         "recall": float(hits[sel].mean()) if sel.any() else float("nan")}
    # planes the sensor hardly sees: under min_fraction of the image in valid depth (black screens, glass)
    seen = areas >= min_fraction
    return {"frames": len(scs), "gt_planes": total, "recall": recalled / max(total, 1),
            "gt_planes_seen": int(seen.sum()), "recall_seen": float(hits[seen].mean()) if seen.any() else float("nan"),
            "SC": float(np.mean(scs)) if scs else float("nan"), "VOI": float(np.mean(vois)) if vois else float("nan"),
            "ms_median": float(np.median(wall) * 1e3) if wall else float("nan"),
            "cpu_ms_median": float(np.median(cpu) * 1e3) if cpu else float("nan"),
            "recall_by_area": by_area, "per_frame": rows}


def main():
    w, h = (int(x) for x in ARGS.size.lower().split("x"))
    ppf = None
    if ARGS.planes_per_frame:
        try:
            ppf = tuple(int(x) for x in ARGS.planes_per_frame.split("-"))
            assert len(ppf) == 2 and 0 <= ppf[0] <= ppf[1]
        except (ValueError, AssertionError):
            sys.exit(f"--planes-per-frame must look like LO-HI (e.g. 8-12), got {ARGS.planes_per_frame!r}")
    datasets = []
    try:
        import planesegnet.synth as synth

        if not hasattr(synth, "render_scene"):
            raise ImportError("planesegnet.synth has no render_scene yet")
        # render once, reuse for every method (rendering is not timed)
        frames = list(synth_frames(ARGS.frames, ARGS.seed, w, h, ARGS.min_plane_fraction, ppf,
                                   merge_coplanar=ARGS.merge_coplanar))
        seeds = ",".join(f[0].split("_")[1] for f in frames)
        what = (f"{ppf[0]}-{ppf[1]} planes/frame, " if ppf else "") + \
            ("coplanar faces merged, " if ARGS.merge_coplanar else "")
        datasets.append((f"synthetic {w}x{h} ({what}seeds {seeds})" if ppf else
                         f"synthetic {w}x{h} ({what}seeds {ARGS.seed}..{ARGS.seed + ARGS.frames - 1})", frames))
    except ImportError as e:
        print(f"note: synthetic frames skipped ({e})", file=sys.stderr)
    scannet = Path(ARGS.scannet) if ARGS.scannet else REPO.parent / "shared" / "data" / "real" / \
        "scannet_planenet_gt_ml3d"
    if scannet.is_dir():
        datasets.append(("ScanNet 256x192 (PlaneNet GT, 3 frames)", list(scannet_frames(scannet))))
    else:
        print(f"note: {scannet} absent, ScanNet samples skipped", file=sys.stderr)
    if ARGS.oracles:
        return print_oracles([d for d in datasets if d[0].startswith("synthetic")])
    methods = [("NDT-RANSAC (ours, RGB-D)", ndt_ransac), ("NDT-RANSAC (ours, depth only)", ndt_ransac_depth)]
    if not ARGS.no_open3d:
        try:
            import open3d  # noqa: F401

            methods += [("Open3D detect_planar_patches", open3d_patches),
                        ("Open3D segment_plane + CC", open3d_iterative)]
        except ImportError:
            print("note: open3d not importable, its baselines are skipped", file=sys.stderr)
    results = []
    for dname, frames in datasets:
        for mname, fn in methods:
            r = evaluate(fn, frames, ARGS.per_frame, ARGS.min_plane_fraction)
            results.append({"dataset": dname, "method": mname, **r})
    if ARGS.json:
        print(json.dumps({"threads": ARGS.threads, "min_plane_fraction": ARGS.min_plane_fraction,
                          "results": results}, indent=1))
        return
    print(f"threads: {ARGS.threads}; ground-truth planes >= {ARGS.min_plane_fraction:.2%} of the image; "
          "SC and VOI over ground-truth planar pixels with valid depth; 'seen planes': only those with at least "
          f"{ARGS.min_plane_fraction:.2%} of the image in valid depth\n")
    print("| data | method | frames | GT planes | recall@0.5 | recall, seen planes | SC | VOI (bits) | ms/frame median "
          "| CPU ms median |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['dataset']} | {r['method']} | {r['frames']} | {r['gt_planes']} | {r['recall']:.3f} | "
              f"{r['recall_seen']:.3f} ({r['gt_planes_seen']}) | {r['SC']:.3f} | {r['VOI']:.3f} | "
              f"{r['ms_median']:.1f} | {r['cpu_ms_median']:.1f} |")
    print("\nrecall@0.5 by ground-truth plane size (valid-depth area / image area):\n")
    bins = list(results[0]["recall_by_area"]) if results else []
    print("| data | method | " + " | ".join(bins) + " |")
    print("|---|---|" + "---|" * len(bins))
    for r in results:
        cells = [f"{v['recall']:.2f} ({v['gt_planes']})" for v in r["recall_by_area"].values()]
        print(f"| {r['dataset']} | {r['method']} | " + " | ".join(cells) + " |")
    if ARGS.per_frame:
        for r in results:
            for row in r["per_frame"]:
                print(r["method"], row)


def print_oracles(datasets):
    """The labeller (RGB-D) and each oracle of labeller_oracles.py on the same frames."""
    from labeller_oracles import oracles

    params = NDTRansacParams()
    print("| data | labels | recall@0.5 | SC | VOI (bits) |\n|---|---|---|---|---|")
    for dname, frames in datasets:
        sums = {}
        for name, rgb, depth, k, gt in frames:
            pred = ndt_ransac(rgb, depth, k, name)
            for what, labels in {"NDT-RANSAC (ours, RGB-D)": pred, **oracles(pred, gt, rgb, depth, params)}.items():
                m = evaluate_frame(gt, labels, depth)
                acc = sums.setdefault(what, [0, 0, [], []])
                acc[0] += m["recalled"]
                acc[1] += m["gt_planes"]
                acc[2].append(m["sc"])
                acc[3].append(m["voi"])
        for what, (rec, tot, sc, voi) in sums.items():
            print(f"| {dname} | {what} | {rec / max(tot, 1):.3f} | {np.mean(sc):.3f} | {np.mean(voi):.3f} |")


if __name__ == "__main__":
    main()
