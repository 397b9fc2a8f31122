"""What limits a model's mask AP50 on a label file with ignore regions: the same detections scored with the pixels
of one kind of ignore region at a time left out of every mask (the --void-pixels convention of planeseg eval,
docs/METRICS.md, restricted to that kind), and with other mask thresholds.

    python bench/mask_limits.py /work/data/labels_tum_fr1_rpy/training_labels_holdout.json [--model FILE] \
        [--reasons no_depth,fragments,border] [--thresholds 0.3,0.4,0.5,0.6] [--limit N]

Rows: COCO (nothing void), each reason alone, all reasons (= planeseg eval --void-pixels), then each mask
threshold in COCO's convention. A reason whose voiding alone lifts mask AP50 most is where the labels and the
masks disagree most.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from planesegnet.evaluation.coco import GroundTruth  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("annotations", type=Path)
    p.add_argument("--model", default=None, help="model file (default: the bundled model)")
    p.add_argument("--reasons", default="no_depth,fragments,border")
    p.add_argument("--thresholds", default="0.3,0.4,0.5,0.6")
    p.add_argument("--limit", type=int, default=None, help="the first N images only")
    args = p.parse_args(argv)

    from planesegnet import PlaneSegNet
    from planesegnet.evaluation.evaluator import COCOEvaluator, model_samples, run_evaluation

    gt = GroundTruth.load(args.annotations)
    ids = [im.id for im in gt.images][: args.limit]
    model = PlaneSegNet.from_pretrained(args.model)
    samples = list(model_samples(gt, model, images_dir=args.annotations.parent, image_ids=ids))

    def score(void, reasons):
        evaluator = COCOEvaluator(gt, void_pixels=void, void_reasons=reasons)
        m = run_evaluation(iter(samples), evaluator, progress=False).metrics
        return m["box"]["AP50"], m["mask"]["AP50"], m["mask"]["AP"]

    print(f"{args.annotations}: {len(ids)} images, model {args.model or 'bundled'}")
    print("| void pixels | box AP50 | mask AP50 | mask AP |\n|---|---|---|---|")
    rows = [("none (COCO)", False, None)]
    rows += [(r, True, {r}) for r in args.reasons.split(",") if r]
    rows.append(("all (--void-pixels)", True, None))
    for name, void, reasons in rows:
        print("| {} | {:.1f} | {:.1f} | {:.1f} |".format(name, *score(void, reasons)))
    print("\n| mask threshold | mask AP50 | mask AP |\n|---|---|---|")
    for t in [float(v) for v in args.thresholds.split(",") if v]:
        model.cfg = replace(model.cfg, post=replace(model.cfg.post, mask_threshold=t))
        again = list(model_samples(gt, model, images_dir=args.annotations.parent, image_ids=ids))
        m = run_evaluation(iter(again), COCOEvaluator(gt), progress=False).metrics
        print(f"| {t:g} | {m['mask']['AP50']:.1f} | {m['mask']['AP']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
