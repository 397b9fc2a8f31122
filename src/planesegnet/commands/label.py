"""``planeseg label``: RGB-D frames -> plane instance annotations (NDT-RANSAC)."""
from __future__ import annotations

import argparse
import sys

from ..errors import InputError

HELP = "label RGB-D frames with plane instances (NDT-RANSAC) -> COCO annotations.json + label maps"

EXAMPLES = """\
  planeseg label --rgbd recordings/room1 --out labels/room1
      generic layout: rgb/, depth/ (uint16), intrinsics.json with depth_scale
  planeseg label --rgbd rgbd_dataset_freiburg1_desk --out tum_fr1_desk --format tum --workers 4
  planeseg label --rgbd nyu_depth_v2_labeled.mat --out nyu_planes --format nyu
  planeseg label --rgbd area_1/data --out s2d3ds/area_1 --format 2d3ds --shard 3/16 --resume
      machine 3 of 16 (0-based); each writes OUT/frames/ and its annotations.shard-3-of-16.json; rerun
      'planeseg label --rgbd ... --out ... --resume' (no --shard) afterwards to assemble annotations.json
  planeseg label --rgbd rgbd_dataset_freiburg1_rpy --out tum_fr1_rpy --sync-depth
      fast camera motion: depth moved to the colour image's time with groundtruth.txt before labelling
  planeseg label --rgbd 7scenes/redkitchen/seq-01 --out redkitchen --format 7scenes
      depth re-projected into the colour camera (7-Scenes' depth is not registered to its colour)
  planeseg label --rgbd 7scenes/redkitchen/seq-01 --out redkitchen_fov --format 7scenes --crop auto
      frames cut to the depth camera's field of view: the colour border that no label can cover goes
  planeseg label --rgbd rgbd_dataset_freiburg1_rpy --out tum_fr1_rpy --resume --training-labels --holdout 0.2
      training labels (planes >= 1 %, fragments / no depth / 2 px outline bands as iscrowd ignore regions),
      the last 20 % of the frames by time held out, 1 s gap: training_labels_{train,holdout}.json
  planeseg label --rgbd scans/scene0000_00 --out sc0 --format scannet --param pixel_distance_sigma=3
  planeseg label --rgbd recordings/room1 --out labels/room1_depth --param colour_split=false
      depth only: without the colour stage that separates skirting, pictures and trims by their colour
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--rgbd", required=True, metavar="DIR", help="RGB-D dataset folder (or a .mat / .npz file)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--format", default="auto",
                   choices=["auto", "generic", "tum", "nyu", "scannet", "2d3ds", "planenet", "7scenes"],
                   help="dataset layout (default: detect)")
    p.add_argument("--workers", type=int, default=1, metavar="N", help="processes to use (default 1)")
    p.add_argument("--shard", metavar="i/n", help="label only frames k with k %% n == i (0 <= i < n)")
    p.add_argument("--resume", action="store_true", help="skip frames already labelled in --out")
    p.add_argument("--camera", choices=["fr1", "fr2", "fr3"], help="TUM camera, if the folder name does not say")
    p.add_argument("--depth-scale", type=float, help="generic layout: override intrinsics.json depth_scale")
    p.add_argument("--sync-depth", action="store_true",
                   help="TUM with groundtruth.txt: move each depth map to its colour image's time with the "
                        "ground-truth motion (fast motion puts depth edges pixels off the colour)")
    p.add_argument("--crop", metavar="BOX",
                   help="cut every frame to BOX before labelling: 'auto' = where the depth camera sees (from the "
                        "depth of up to 40 frames; the colour border without depth goes), or x0,y0,x1,y1 in "
                        "pixels (x1, y1 exclusive); the cut colour images are written to OUT/rgb/ (PNG)")
    p.add_argument("--seed", type=int, default=0, help="RANSAC seed (mixed with each frame name)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="override a labeller parameter (see planesegnet.labelling.NDTRansacParams), repeatable")
    p.add_argument("--limit", type=int, metavar="N", help="only the first N frames of the dataset")
    t = p.add_argument_group("training labels (planesegnet.labelling.training_labels; docs/TRAINING.md)")
    t.add_argument("--training-labels", action="store_true",
                   help="also write OUT/training_labels.json: planes >= --min-area, ignore regions as iscrowd")
    t.add_argument("--min-area", type=float, default=0.01, metavar="F",
                   help="a training plane covers at least F of the image (default 0.01)")
    t.add_argument("--fragments", choices=["ignore", "drop"], default="ignore",
                   help="labelled instances under --min-area: ignore regions (default) or background")
    t.add_argument("--no-depth", choices=["ignore", "background"], default="ignore",
                   help="depth-less pixels that no plane covers: ignore regions (default) or background")
    t.add_argument("--border-ignore", type=int, default=2, metavar="PX",
                   help="ignore band of PX pixels on each side of a plane outline (default 2; 0 = none)")
    t.add_argument("--grow-no-depth", type=float, default=0.0, metavar="DE",
                   help="depth-less pixels that continue a plane they touch (no colour edge between, colour within "
                        "DE of the plane's, CIELAB; the ray meets the plane in front) join it instead of being "
                        "ignore regions (labelling/depthless.py; default 0 = off; 10 as measured in "
                        "docs/TRAINING.md, Real data)")
    t.add_argument("--holdout", type=float, default=None, metavar="F",
                   help="time split: the last F of the frames -> training_labels_holdout.json (+ "
                        "annotations_holdout.json, all planes), the rest -> training_labels_train.json")
    t.add_argument("--holdout-gap", type=float, default=1.0, metavar="S",
                   help="training frames end at least S time units before the hold-out (default 1), in the reader's timestamps: TUM seconds; 7-Scenes frame numbers, 30 per second (1 s = 30)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parse_params(items, seed):
    from dataclasses import fields

    from ..labelling import NDTRansacParams

    defaults = NDTRansacParams()
    types = {f.name: type(getattr(defaults, f.name)) for f in fields(defaults)}
    changes = {"seed": seed}
    for item in items:
        if "=" not in item:
            raise InputError(f"--param {item!r}: expected KEY=VALUE")
        key, value = item.split("=", 1)
        if key not in types:
            raise InputError(f"--param {key}: unknown parameter (have {', '.join(sorted(types))})")
        t = types[key]
        try:
            if t is bool:
                if value.lower() not in ("1", "0", "true", "false", "yes", "no"):
                    raise ValueError(value)
                changes[key] = value.lower() in ("1", "true", "yes")
            elif t is tuple:
                changes[key] = tuple(float(x) for x in value.split(","))
            else:
                changes[key] = t(value)
        except ValueError:
            raise InputError(f"--param {key}={value}: expected a {t.__name__}") from None
    return defaults.replace(**changes).validate()


def run(args) -> int:
    from ..labelling.runner import label_dataset, parse_shard

    if args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    shard = parse_shard(args.shard)
    params = _parse_params(args.param, args.seed)
    options = {}
    if args.camera:
        if args.format not in ("tum", "auto"):
            raise InputError("--camera applies to --format tum only")
        options["camera"] = args.camera
    if args.depth_scale is not None:
        options["depth_scale"] = args.depth_scale
    if args.sync_depth:
        from ..data.rgbd import detect_format

        if (args.format if args.format != "auto" else detect_format(args.rgbd)) != "tum":
            raise InputError("--sync-depth applies to TUM sequences (--format tum) only")
        options["sync_depth"] = True
    rules = None
    if args.training_labels or args.holdout is not None:
        from ..labelling.training_labels import TrainingLabelRules

        if shard[1] > 1:
            raise InputError("--training-labels: run it once all shards are done (without --shard)")
        rules = TrainingLabelRules(min_area=args.min_area, fragments=args.fragments, no_depth=args.no_depth,
                                   border_px=args.border_ignore, grow_no_depth=args.grow_no_depth).validate()
    summary = label_dataset(args.rgbd, args.out, format=args.format, workers=args.workers, shard=shard,
                            resume=args.resume, params=params, progress=not args.quiet, limit=args.limit,
                            reader_options=options, crop=args.crop)
    if summary.crop is not None:
        x0, y0, x1, y1 = summary.crop
        print(f"frames cut to x {x0}..{x1 - 1}, y {y0}..{y1 - 1} ({x1 - x0}x{y1 - y0} pixels)")
    for name, message in summary.failed:
        print(f"planeseg label: {name}: {message}", file=sys.stderr)
    done = summary.labelled + summary.skipped
    print(f"labelled {summary.labelled} frame(s), skipped {summary.skipped} already done, "
          f"{len(summary.failed)} failed, of {summary.selected} in this run ({summary.seconds:.1f} s)")
    if summary.shard_annotations:
        print(f"shard annotations: {summary.shard_annotations}")
    if summary.annotations:
        print(f"annotations: {summary.annotations}")
    elif done == summary.selected:
        print("annotations.json not written yet: other shards are not finished (rerun with --resume and no "
              "--shard once they are)")
    if rules is not None:
        from ..data.rgbd import open_rgbd
        from ..labelling.training_labels import write_training_labels

        reader = open_rgbd(args.rgbd, args.format, **options)
        if summary.crop is not None:
            from ..data.crop import CroppedReader

            reader = CroppedReader(reader, summary.crop)
        result = write_training_labels(args.out, reader, rules, holdout=args.holdout,
                                       holdout_gap_s=args.holdout_gap, progress=not args.quiet)
        ignored = ", ".join(f"{k} {v:g} %" for k, v in result["ignored_pct"].items())
        print(f"training labels: {result['planes']} planes in {result['frames']} frames "
              f"({result['planes'] / max(result['frames'], 1):.1f} per frame); ignored pixels: {ignored}")
        for path in result["files"].values():
            print(f"training labels: {path}")
    return 1 if summary.failed else 0
