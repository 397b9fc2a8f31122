"""Models on real frames (and the synthetic validation set), as issue 14 asks: box / mask AP50, mask AP, SC and VOI
for planes >= 1 % of the image and for all labelled planes, plus why masks fail where boxes succeed (mask IoU of
the detections whose box is right, by plane size, next to the IoU of simply filling that box).

    python bench/bench_real.py --model old=src/planesegnet/assets/models/planesegnet_lite.safetensors \
        --model new=runs/lite_v2/model.safetensors [--sets tum,7scenes,scannet,synth] [--out DIR]

Sets (labels from `planeseg label --training-labels`, docs/TRAINING.md "Real data"; the paths are flags):
  tum       TUM fr1_rpy time hold-out: the last 20 % of the frames, >= 1 s after the last training frame
  7scenes   7-Scenes redkitchen, every 4th frame of our 500 (= every 8th of the recording), never trained on
  scannet   the ScanNet frames of ../shared with PlaneNet's plane ground truth (not our labeller's)
  synth     the 300 synthetic validation scenes (planes >= 1 % only)
  synth_merged  the same scenes with coplanar faces that touch as one plane (`planeseg synth --merge-coplanar`,
            /work/data/synth_val_merged and val_merged_1pct.json: docs/TRAINING.md); not in the default --sets
Each set is scored by `planeseg eval --json` in a subprocess (the same code a user runs); ignore regions of the
training labels (iscrowd) are COCO crowd regions there: detections on them count neither way. Where a set has
ignore regions it is scored a second time with `--void-pixels` (their pixels left out of every mask, Cityscapes'
void convention, docs/METRICS.md): the "(void)" columns.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

DATA = Path("/work/data")
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"


def _subset(annotations: Path, out: Path, every: int) -> Path:
    """Every ``every``-th image of an annotation file (by order), file_name made absolute."""
    data = json.loads(annotations.read_text())
    root = annotations.parent
    keep = {im["id"] for i, im in enumerate(data["images"]) if i % every == 0}
    data["images"] = [dict(im, file_name=str((root / im["file_name"]).resolve()))
                      for im in data["images"] if im["id"] in keep]
    data["annotations"] = [a for a in data["annotations"] if a["image_id"] in keep]
    out.write_text(json.dumps(data))
    return out


def _scannet(out_dir: Path, min_area: float) -> Path:
    """COCO annotations of the ScanNet samples' PlaneNet plane ground truth (planes >= min_area of the image)."""
    from planesegnet.data.coco import write_plane_annotations
    from planesegnet.data.rgbd_planenet import PlaneNetNpzReader
    from planesegnet.utils.io import write_image_atomic

    reader = PlaneNetNpzReader(SHARED / "real" / "scannet_planenet_gt_ml3d")
    images, masks = [], []
    for i in range(len(reader)):
        frame = reader.load(i)
        h, w = frame.gt_labels.shape
        rel = f"rgb/{frame.name}.png"
        if not (out_dir / rel).exists():
            write_image_atomic(out_dir / rel, frame.rgb)
        ids = [k for k in np.unique(frame.gt_labels) if k > 0 and (frame.gt_labels == k).mean() >= min_area]
        images.append({"id": i + 1, "file_name": rel, "width": w, "height": h})
        masks.append(np.stack([frame.gt_labels == k for k in ids]) if ids else np.zeros((0, h, w), bool))
    path = out_dir / f"annotations_{'1pct' if min_area else 'all'}.json"
    write_plane_annotations(path, images, masks)
    return path


def sets(names: list[str], scratch: Path, seven_every: int = 4, *, tum: Path | None = None,
         seven: Path | None = None) -> list[tuple[str, str, Path, Path]]:
    """(set, planes, annotation file, image root) for each requested set."""
    out = []
    tum = tum or DATA / "labels_tum_fr1_rpy"
    seven = seven or DATA / "labels_7scenes"
    if "tum" in names:
        out += [("TUM fr1_rpy hold-out", ">= 1 %", tum / "training_labels_holdout.json", tum),
                ("TUM fr1_rpy hold-out", "all", tum / "annotations_holdout.json", tum)]
    if "7scenes" in names:
        out += [("7-Scenes redkitchen", ">= 1 %",
                 _subset(seven / "training_labels.json", scratch / "7s_1pct.json", seven_every), scratch),
                ("7-Scenes redkitchen", "all",
                 _subset(seven / "annotations.json", scratch / "7s_all.json", seven_every), scratch)]
    if "scannet" in names:
        folder = scratch / "scannet"
        out += [("ScanNet (PlaneNet GT)", ">= 1 %", _scannet(folder, 0.01), folder),
                ("ScanNet (PlaneNet GT)", "all", _scannet(folder, 0.0), folder)]
    if "synth" in names:
        out += [("synthetic validation", ">= 1 %", DATA / "val_1pct.json", DATA / "synth_val")]
    if "synth_merged" in names:
        out += [("synthetic validation, coplanar faces merged", ">= 1 %", DATA / "val_merged_1pct.json",
                 DATA / "synth_val_merged")]
    return out


def evaluate(model: str, annotations: Path, images: Path, extra=()) -> dict:
    cmd = [sys.executable, "-m", "planesegnet", "eval", "--model", model, "--annotations", str(annotations),
           "--images", str(images), "--json", *extra]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}\n{done.stderr.strip().splitlines()[-1] if done.stderr else ''}")
    return json.loads(done.stdout)


def has_crowd(annotations: Path) -> bool:
    return any(a.get("iscrowd") for a in json.loads(annotations.read_text())["annotations"])


def mask_vs_box(model_path: str, annotations: Path, images: Path, *, bins=(0.01, 0.03, 0.1, 1.01)) -> dict:
    """For every ground-truth plane (>= 1 %, not crowd) whose best detection (any score) has box IoU >= 0.5: the
    mask IoU of that detection and of its box filled, the mask's precision and recall (medians per plane-size bin),
    and where its wrong pixels fall, as mean shares of the predicted mask: on another labelled plane, in an ignore
    region (iscrowd: no depth, fragments, outline bands) or on unlabelled pixels."""
    import torch
    from PIL import Image
    from pycocotools import mask as mask_utils

    from planesegnet import PlaneSegNet
    from planesegnet.ops.boxes import box_iou

    model = PlaneSegNet.from_pretrained(model_path)
    data = json.loads(annotations.read_text())
    by_image: dict = {}
    crowd: dict = {}
    for a in data["annotations"]:
        (crowd if a.get("iscrowd") else by_image).setdefault(a["image_id"], []).append(a)
    rows = []
    for im in data["images"]:
        gts = by_image.get(im["id"], [])
        if not gts:
            continue
        rgb = np.asarray(Image.open(images / im["file_name"]).convert("RGB"))
        planes = model.predict(rgb, score_threshold=0.0)
        if len(planes) == 0:
            continue
        gt_masks = np.stack([mask_utils.decode(a["segmentation"]).astype(bool) for a in gts])
        labelled = gt_masks.any(axis=0)
        ignored = np.zeros_like(labelled)
        for a in crowd.get(im["id"], []):
            ignored |= mask_utils.decode(a["segmentation"]).astype(bool)
        gt_boxes = torch.tensor([[a["bbox"][0], a["bbox"][1], a["bbox"][0] + a["bbox"][2],
                                  a["bbox"][1] + a["bbox"][3]] for a in gts], dtype=torch.float32)
        ious = box_iou(gt_boxes, planes.boxes.float())  # (G, N)
        for g in range(len(gts)):
            j = int(ious[g].argmax())
            if float(ious[g, j]) < 0.5:
                continue
            pred = planes.masks[j].numpy()
            x1, y1, x2, y2 = [int(round(v)) for v in planes.boxes[j].tolist()]
            filled = np.zeros_like(pred)
            filled[max(y1, 0):y2, max(x1, 0):x2] = True
            gt = gt_masks[g]

            def iou(m):
                return float((m & gt).sum()) / max(float((m | gt).sum()), 1.0)

            size = max(float(pred.sum()), 1.0)
            wrong = pred & ~gt
            rows.append((gt.mean(), iou(pred), iou(filled), float((pred & gt).sum()) / size,
                         float((pred & gt).sum()) / max(float(gt.sum()), 1.0),
                         float((wrong & labelled).sum()) / size, float((wrong & ignored & ~labelled).sum()) / size,
                         float((wrong & ~ignored & ~labelled).sum()) / size))

    def summary(sel):
        med = (lambda k: float(np.median([r[k] for r in sel])) if sel else None)
        mean = (lambda k: float(np.mean([r[k] for r in sel])) if sel else None)
        return {"n": len(sel), "mask_iou": med(1), "box_fill_iou": med(2), "precision": med(3), "recall": med(4),
                "wrong_other_plane": mean(5), "wrong_ignore": mean(6), "wrong_unlabelled": mean(7)}

    out = {f"{100 * lo:g}-{100 * min(hi, 1):g} %": summary([r for r in rows if lo <= r[0] < hi])
           for lo, hi in zip(bins[:-1], bins[1:])}
    out["all"] = summary(rows)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", action="append", required=True, metavar="NAME=PATH")
    p.add_argument("--sets", default="tum,7scenes,scannet,synth")
    p.add_argument("--rescore", default=None, help="pass --rescore to every eval (ablation)")
    p.add_argument("--no-analysis", action="store_true", help="skip the mask-vs-box analysis")
    p.add_argument("--out", default=None, help="write results.json here")
    p.add_argument("--seven-every", type=int, default=4,
                   help="7-Scenes: every N-th image of the label files (default 4, of all 500 frames labelled; 1 "
                        "where only those frames were labelled, `planeseg label ... --shard 0/4`)")
    p.add_argument("--tum", type=Path, default=None, metavar="DIR",
                   help="TUM labeller folder (default /work/data/labels_tum_fr1_rpy; the depth field of view: "
                        "/work/data/labels_tum_fr1_rpy_fov, labelled with --crop auto)")
    p.add_argument("--seven", type=Path, default=None, metavar="DIR",
                   help="7-Scenes labeller folder (default /work/data/labels_7scenes; or labels_7scenes_fov)")
    args = p.parse_args(argv)
    models = [m.split("=", 1) for m in args.model]
    scratch = Path(tempfile.mkdtemp(prefix="bench_real_"))
    table, results = [], {}
    extra = ("--rescore", args.rescore) if args.rescore else ()
    for set_name, planes, ann, root in sets(args.sets.split(","), scratch, args.seven_every, tum=args.tum,
                                               seven=args.seven):
        for name, path in models:
            r = evaluate(path, ann, root, extra)
            # the void convention (docs/METRICS.md) where the labels have ignore regions; the same numbers elsewhere
            v = evaluate(path, ann, root, (*extra, "--void-pixels")) if has_crowd(ann) else r
            sc, voi = r["SC"], r["VOI"]
            conv = next(iter(sc))
            results.setdefault(f"{set_name} | {planes}", {})[name] = r
            results.setdefault(f"{set_name} | {planes} | void pixels", {})[name] = v
            table.append(f"| {set_name} | {planes} | {name} | {r['images']} | {r['box_AP50']:.1f} | "
                         f"{r['mask_AP50']:.1f} | {r['mask_AP']:.1f} | {v['mask_AP50']:.1f} | {v['mask_AP']:.1f} | "
                         f"{sc[conv]:.3f} | {voi[conv]:.3f} |")
            print(table[-1], flush=True)
    print("\n| set | planes | model | images | box AP50 | mask AP50 | mask AP | mask AP50 (void) | mask AP (void) "
          "| SC | VOI |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(table))
    if not args.no_analysis:
        print("\ndetections whose box is right (box IoU >= 0.5): mask IoU vs filling the box, precision, recall "
          "(medians), where the wrong pixels fall (mean share of the mask):")
        for set_name, planes, ann, root in sets(args.sets.split(","), scratch, args.seven_every, tum=args.tum,
                                               seven=args.seven):
            if planes != ">= 1 %":
                continue
            for name, path in models:
                a = mask_vs_box(path, ann, root)
                results.setdefault("mask_vs_box", {}).setdefault(set_name, {})[name] = a
                for k, v in a.items():
                    if not v["n"]:
                        continue
                    print(f"{set_name:24s} {name:6s} {k:9s} n {v['n']:4d}  mask IoU {v['mask_iou']:.2f} / box "
                          f"{v['box_fill_iou']:.2f}  precision {v['precision']:.2f} recall {v['recall']:.2f}  wrong "
                          f"pixels: other plane {v['wrong_other_plane']:.2f}, ignore {v['wrong_ignore']:.2f}, "
                          f"unlabelled {v['wrong_unlabelled']:.2f}", flush=True)
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "results.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
