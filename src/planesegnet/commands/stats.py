"""``planeseg stats``: the paper's Table I (overlap %, IoU 25-50 %, IoU >= 50 %, large-instance %) for any COCO
annotation file, with planes per image and histograms of instance size and pairwise box IoU."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..utils.io import write_json_atomic

HELP = "dataset statistics of the paper's Table I: box overlap, pairwise IoU, large instances, planes per image"

EXAMPLES = """\
  # Table I for a plane annotation file, with histograms
  planeseg stats labelled/annotations.json --out stats-2d3ds

  # as the paper did it: 2,000 random images, as JSON
  planeseg stats annotations.json --sample 2000 --seed 0 --json

definitions (all instances of all categories; crowd regions are skipped):
  overlapping pair  two boxes of one image with IoU > 0
  Overlap (%)       frames with at least one overlapping pair / frames
  IoU 25-50 (%)     overlapping pairs with 0.25 <= IoU < 0.5 / overlapping pairs
  IoU >= 50 (%)     overlapping pairs with IoU >= 0.5 / overlapping pairs
  Large (%)         instances whose mask area is > 10 % of the frame / instances
outputs with --out DIR: stats.json, instance_sizes.png, pair_iou.png
"""


def add_arguments(parser) -> None:
    parser.add_argument("annotations", metavar="A.json", help="COCO instance annotation file")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="write stats.json, instance_sizes.png and pair_iou.png here")
    parser.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    parser.add_argument("--sample", type=int, default=None, metavar="N",
                        help="use N random images (the paper used 2,000) instead of all")
    parser.add_argument("--seed", type=int, default=0, help="random seed for --sample (default 0)")
    parser.add_argument("--large-fraction", type=float, default=0.10, metavar="F",
                        help="an instance is large when its mask covers more than F of the frame (default 0.10)")


def run(args) -> int:
    from ..evaluation.report import format_stats_table, plot_statistics
    from ..evaluation.statistics import load_statistics

    if not (0.0 < args.large_fraction < 1.0):
        raise InputError(f"--large-fraction must be between 0 and 1, got {args.large_fraction}")
    stats = load_statistics(args.annotations, sample=args.sample, rng=np.random.default_rng(args.seed),
                            large_fraction=args.large_fraction)
    summary = stats.to_dict()
    summary["annotations"] = str(args.annotations)
    summary["sample"] = args.sample
    summary["seed"] = args.seed if args.sample is not None else None

    written = []
    if args.out is not None:
        out = Path(args.out)
        write_json_atomic(out / "stats.json", summary, indent=2)
        written = [out / "stats.json"] + plot_statistics(
            out, instance_size_fractions=stats.instance_size_fractions, overlap_ious=stats.overlap_ious,
            large_fraction=stats.large_fraction)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_stats_table(summary, source=str(args.annotations)))
    for path in written:
        print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    return 0
