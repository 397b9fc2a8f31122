"""Sweep the suppression at inference: Fast NMS thresholds and FF-NMS (N1, N2, T) on a validation set.

    python bench/sweep_ffnms.py --model M --annotations VAL/annotations.json --images VAL [--limit 300] [--json]

The network runs once per image; only the suppression and mask assembly are repeated per setting, and every
setting is scored with the same COCOeval pipeline as `planeseg eval` (AP in percent).
"""
from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
from planesegnet import PlaneSegNet  # noqa: E402
from planesegnet.evaluation.coco import GroundTruth  # noqa: E402
from planesegnet.evaluation.evaluator import COCOEvaluator, EvalSample  # noqa: E402
from planesegnet.ops.postprocess import assemble, detect  # noqa: E402
from planesegnet.utils.io import read_rgb  # noqa: E402


def settings():
    yield {"nms": "fast", "iou_threshold": 0.5}
    yield {"nms": "fast", "iou_threshold": 0.7}
    yield {"nms": "greedy", "iou_threshold": 0.5}
    for n1, n2, t in itertools.product((0.3, 0.5), (0.7, 0.9), (0.5, 0.8, 0.95)):
        yield {"nms": "ff", "iou_low": n1, "iou_high": n2, "similarity": t}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default=None)
    ap.add_argument("--annotations", required=True)
    ap.add_argument("--images", required=True)
    ap.add_argument("--limit", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    model = PlaneSegNet.from_pretrained(args.model)
    gt = GroundTruth.load(args.annotations)
    ids = sorted(i.id for i in gt.images)[: args.limit]
    cached = []
    h, w = model.input_size
    anchors = model.network.anchors(h, w)
    t0 = time.perf_counter()
    for image_id in ids:
        info = gt.image(image_id)
        rgb = read_rgb(Path(args.images) / info.file_name)
        x, lbs = model.preprocess([rgb])
        out = model.forward(x)
        cached.append((info, gt.planes(image_id), lbs[0], [t[0] for t in out[:4]]))
    network_s = time.perf_counter() - t0
    p = model.cfg.post
    rows = []
    for s in settings():
        ev = COCOEvaluator(gt)
        ev.reset()
        kept = 0
        for info, gt_planes, lb, (box, cls, coef, proto) in cached:
            kw = dict(nms=s["nms"], conf_threshold=p.conf_threshold, top_k=p.top_k, max_detections=p.max_detections,
                      iou_threshold=s.get("iou_threshold", p.iou_threshold), iou_low=s.get("iou_low", p.iou_low),
                      iou_high=s.get("iou_high", p.iou_high), similarity=s.get("similarity", p.similarity),
                      input_size=(h, w))
            det = detect(box, cls, coef, anchors, **kw)
            planes = assemble(det, proto, lb, proto_stride=model.network.proto_stride,
                              mask_threshold=p.mask_threshold, score_threshold=0.0)
            kept += int((planes.scores > p.score_threshold).sum())
            ev.process(EvalSample(image=info, gt=gt_planes, pred=planes))
        m = ev.evaluate()
        rows.append({**s, "box_AP50": m["box"]["AP50"], "mask_AP50": m["mask"]["AP50"],
                     "mask_AP": m["mask"]["AP"], "planes_per_image": kept / len(cached)})
    if args.json:
        print(json.dumps({"images": len(cached), "network_s": network_s, "rows": rows}))
        return 0
    print(f"{len(cached)} images; settings scored with COCOeval (AP in %); planes/image above score "
          f"{p.score_threshold}")
    print("| suppression | N1 / IoU | N2 | T | box AP50 | mask AP50 | mask AP | planes/image |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        n1 = r.get("iou_low", r.get("iou_threshold"))
        print(f"| {r['nms']} | {n1} | {r.get('iou_high', '')} | {r.get('similarity', '')} | {r['box_AP50']:.2f} | "
              f"{r['mask_AP50']:.2f} | {r['mask_AP']:.2f} | {r['planes_per_image']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
