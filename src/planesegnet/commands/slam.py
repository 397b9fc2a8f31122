"""``planeseg slam``: an RGB-D sequence -> camera trajectory, planar map and map-consistent plane labels."""
from __future__ import annotations

import json

from ..errors import InputError
from ._args import parse_int

HELP = "planar RGB-D SLAM: trajectory, plane map and per-frame labels with map-consistent ids (GTSAM iSAM2)"

EXAMPLES = """\
  planeseg slam rgbd_dataset_freiburg1_rpy --out slam-rpy --planes labeller
      TUM layout; groundtruth.txt in the folder gives OUT/report.json with ATE/RPE (evo) and trajectory.png
  planeseg slam 7scenes/redkitchen/seq-01 --out slam-kitchen --planes network
      PlaneSegNet masks (bundled model) with planes fitted to the depth
  planeseg slam recordings/room1 --out slam-room1 --planes none --gt room1_groundtruth.txt --json
      generic layout (rgb/, depth/, intrinsics.json); ground truth from a TUM-format file
  planeseg synth seq --sequence 60 && planeseg slam seq --out seq-slam
      a synthetic sequence with exact poses and plane ids
"""


def add_arguments(p) -> None:
    p.add_argument("sequence", metavar="SEQ", help="RGB-D sequence folder (TUM, 7-Scenes, generic, ...)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--planes", default="labeller", choices=["network", "labeller", "none"],
                   help="plane observations: PlaneSegNet masks + depth fit, NDT-RANSAC on depth, or points only "
                        "(default labeller)")
    p.add_argument("--model", metavar="FILE", help="model file for --planes network (default: the bundled model)")
    p.add_argument("--gt", metavar="FILE", help="ground-truth trajectory, TUM format (default: the dataset's own poses)")
    p.add_argument("--format", default="auto", help="dataset layout (default: detect)")
    p.add_argument("--limit", default=None, metavar="N", help="only the first N frames")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from pathlib import Path

    from ..data.rgbd import open_rgbd
    from ..slam.pipeline import SlamPipeline, summary_line
    from ..slam.planes import plane_source

    limit = None if args.limit is None else parse_int("--limit", args.limit, 1)
    seq = Path(args.sequence)
    if not seq.exists():
        raise InputError(f"{seq}: no such sequence folder")
    reader = open_rgbd(seq, args.format)
    if len(reader) == 0:
        raise InputError(f"{seq}: the sequence has no frames")
    if args.model and args.planes != "network":
        raise InputError("--model is only used with --planes network")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    gt = None
    if args.gt:
        from ..slam.evaluation import read_tum

        gt = read_tum(args.gt)
    planes = plane_source(args.planes, args.model)
    report = SlamPipeline(reader, out, planes=planes, gt=gt, progress=not (args.quiet or args.json),
                          limit=limit).run()
    if args.json:
        print(json.dumps(report))
    else:
        print(f"{summary_line(report)}; wrote {out}/ (trajectory.txt, map.ply, planes.json, labels/, report.json)")
    return 0
