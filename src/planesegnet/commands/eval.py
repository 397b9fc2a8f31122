"""``planeseg eval``: AP^box_50, AP^mask_50 and COCO AP (pycocotools' COCOeval), VOI / RI / SC in two pixel
conventions, and FPS, for a model or for any method's COCO results file."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..errors import InputError, PlaneSegError
from ..utils.io import read_json, write_json_atomic

HELP = "score plane predictions: AP^box_50, AP^mask_50, COCO AP, VOI/RI/SC (two pixel conventions), FPS"

EXAMPLES = """\
  # the bundled model on what `planeseg label --rgbd tum --out tum-labels` wrote (file_name entries are
  # relative to the annotation file's folder, the default image root)
  planeseg eval --annotations tum-labels/annotations.json --depth tum/depth --out eval-tum

  # annotations whose file_name entries are relative to some other folder
  planeseg eval --annotations nyu/val.json --images /data/nyu/images

  # your own model file; print the report as one JSON object
  planeseg eval --model runs/lite/model.safetensors --annotations A.json --json

  # score another method's COCO results file the same way (no model, no images needed)
  planeseg eval --results planercnn_results.json --annotations A.json --depth DIR/depth --out eval-planercnn

outputs with --out DIR: report.json, per_image.csv, pr_curve.png (and results.json with all model candidates)

metrics:
  AP: COCOeval for the one class "plane"; AP = AP@[.5:.95]; values in percent; every candidate is scored
      (the model is run with score_threshold=0), at most 100 per image as COCOeval does.
  VOI (bits, lower is better), RI, SC as PlaneRCNN defines them (non-planar pixels are one more segment on both
      sides), over the predictions with score > --seg-score-threshold, in two pixel conventions:
      valid_depth  pixels with ground-truth depth > 0 (PlaneRCNN); named all_pixels when no --depth is given
      gt_planar    ground-truth planar pixels only (PlaneTR / PlaneRecTR)
  FPS: images / total seconds of the model's predict calls (first call excluded as warm-up).
  An empty results list is valid: every AP is 0 (with a warning).
"""


def add_arguments(parser) -> None:
    parser.add_argument("--annotations", required=True, metavar="A.json",
                        help="ground truth: COCO instance JSON with the category plane (id 1)")
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--model", metavar="M", default=None,
                        help="model file to run (default: the bundled model)")
    source.add_argument("--results", metavar="R.json", default=None,
                        help="score a COCO results file instead of running a model")
    parser.add_argument("--images", metavar="DIR", default=None,
                        help="folder the annotation file's file_name entries are relative to "
                             "(default: the folder of the annotation file, as planeseg label / synth write them)")
    parser.add_argument("--depth", metavar="DIR", default=None,
                        help="ground-truth depth <stem>.png (uint16) for the valid-depth pixel convention")
    parser.add_argument("--depth-scale", type=float, default=None, metavar="S",
                        help="raw depth units per metre (default: depth_scale of DIR/../intrinsics.json, else 1000)")
    parser.add_argument("--seg-score-threshold", type=float, default=None, metavar="S",
                        help="predictions with score > S make the label map for VOI/RI/SC "
                             "(default: the model's score threshold; 0.5 for a results file)")
    parser.add_argument("--rescore", choices=("none", "mask_mean", "maskiou"), default=None,
                        help="final score of a detection (default: the model's own; for ablations)")
    parser.add_argument("--nms", choices=("ff", "fast", "greedy", "none"), default=None,
                        help="suppression used by the model (default: the model's own; for ablations)")
    parser.add_argument("--void-pixels", action="store_true",
                        help="leave the pixels of the annotation file's ignore regions (iscrowd: 1, e.g. no depth) "
                             "out of every predicted and ground-truth mask before mask IoU (Cityscapes' void "
                             "convention; default: COCO's, where they count against a predicted mask)")
    parser.add_argument("--runtime", choices=("torch", "onnx"), default="torch",
                        help="run the model in torch or onnxruntime (a .onnx --model always uses onnxruntime)")
    parser.add_argument("--device", default="cpu", help="torch device for the model, e.g. cuda (default cpu)")
    parser.add_argument("--limit", type=int, default=None, metavar="N",
                        help="evaluate only the first N images of the annotation file")
    parser.add_argument("--out", metavar="DIR", default=None, help="write report.json, per_image.csv, pr_curve.png")
    parser.add_argument("--json", action="store_true", help="print the report as one JSON object on stdout")


def _depth_scale(depth_dir: Path, option) -> float:
    if option is not None:
        scale = option
        where = "--depth-scale"
    else:
        intrinsics = depth_dir.parent / "intrinsics.json"
        if not intrinsics.is_file():
            return 1000.0
        data = read_json(intrinsics)
        scale = data.get("depth_scale", 1000.0) if isinstance(data, dict) else None
        where = str(intrinsics)
    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not math.isfinite(scale) or scale <= 0:
        raise InputError(f"{where}: depth_scale must be a positive number, got {scale!r}")
    return float(scale)


def _model_score_threshold(model) -> float:
    """The score threshold ``model.predict`` applies by default (so VOI/RI/SC see what users see)."""
    candidates = (("cfg", "post", "score_threshold"), ("score_threshold",), ("config", "post", "score_threshold"))
    for path in candidates:
        value = model
        try:
            for name in path:
                value = getattr(value, name)
        except AttributeError:
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    return 0.3  # PostprocessConfig.score_threshold's default


def _load_model(path, *, device: str = "cpu", runtime: str = "torch"):
    try:
        from planesegnet import PlaneSegNet  # imported here: evaluating a results file needs no model code
    except ImportError as e:
        raise PlaneSegError(f"the PlaneSegNet model is not available in this installation ({e}); "
                            f"score a results file with --results instead") from None
    import torch

    try:
        kind = torch.device(device).type
    except RuntimeError as e:
        raise InputError(f"--device {device}: {e}") from None
    if kind == "cuda" and not torch.cuda.is_available():
        raise InputError(f"--device {device}: CUDA is not available on this machine")
    return PlaneSegNet.from_pretrained(path, device=device, runtime=runtime)


def run(args) -> int:
    from ..evaluation.coco import GroundTruth, load_results, results_to_json
    from ..evaluation.evaluator import (COCOEvaluator, DatasetEvaluators, SegmentationEvaluator,
                                        SpeedEvaluator, check_files_exist, depth_path, model_samples,
                                        results_samples, run_evaluation)
    from ..evaluation.report import build_eval_report, format_eval_table, plot_pr_curves, write_csv_atomic

    say = (lambda msg: print(msg, file=sys.stderr)) if args.json else print
    gt = GroundTruth.load(args.annotations)
    for w in gt.warnings:
        print(f"planeseg eval: warning: {w}", file=sys.stderr)
    if args.limit is not None and args.limit <= 0:
        raise InputError(f"--limit must be positive, got {args.limit}")
    image_ids = [img.id for img in gt.images][: args.limit]
    if args.seg_score_threshold is not None and not (0.0 <= args.seg_score_threshold <= 1.0):
        raise InputError(f"--seg-score-threshold must be in [0, 1], got {args.seg_score_threshold}")

    depth_dir, depth_scale = None, None
    if args.depth is not None:
        depth_dir = Path(args.depth)
        if not depth_dir.is_dir():
            raise InputError(f"--depth {depth_dir}: not a folder")
        depth_scale = _depth_scale(depth_dir, args.depth_scale)
        check_files_exist([depth_path(depth_dir, gt.image(i)) for i in image_ids], what="depth")
    conventions = ("valid_depth" if depth_dir is not None else "all_pixels", "gt_planar")

    failures: list = []
    meta = {"annotations": str(args.annotations), "depth": None if depth_dir is None else str(depth_dir),
            "depth_scale": depth_scale, "mask_pixels": "void_pixels" if args.void_pixels else "coco"}
    if args.results is not None:
        if args.nms is not None or args.rescore is not None:
            raise InputError("--nms and --rescore apply to a model run, not to a results file")
        results = load_results(args.results, gt)
        threshold = 0.5 if args.seg_score_threshold is None else args.seg_score_threshold
        samples = results_samples(gt, results, image_ids=image_ids, depth_dir=depth_dir,
                                  depth_scale=depth_scale or 1000.0)
        meta["results"] = str(args.results)
    else:
        # file_name is relative to the image root: --images, else the annotation file's folder (DESIGN.md),
        # which is what `planeseg label` and `planeseg synth` write, so their output needs no --images
        images_dir = Path(args.images) if args.images is not None else Path(args.annotations).resolve().parent
        if not images_dir.is_dir():
            raise InputError(f"--images {images_dir}: not a folder")
        try:
            check_files_exist([images_dir / gt.image(i).file_name for i in image_ids], what="image")
        except InputError as e:
            root = "--images" if args.images is not None else f"the folder of {args.annotations}"
            raise InputError(f"{e} (file_name is relative to {root}; --images DIR sets another image root)") from None
        model = _load_model(args.model, device=args.device, runtime=args.runtime)
        if args.rescore is not None:
            from dataclasses import replace

            model.cfg = replace(model.cfg, post=replace(model.cfg.post, rescore=args.rescore))
        threshold = (_model_score_threshold(model) if args.seg_score_threshold is None
                     else args.seg_score_threshold)
        samples = model_samples(gt, model, images_dir=images_dir, image_ids=image_ids, depth_dir=depth_dir,
                                depth_scale=depth_scale or 1000.0, nms=args.nms, failures=failures)
        meta.update(model=args.model or "bundled", nms=args.nms or "model default",
                    rescore=args.rescore or "model default", device=args.device)

    coco_evaluator = COCOEvaluator(gt, void_pixels=args.void_pixels)
    evaluator = DatasetEvaluators([coco_evaluator, SegmentationEvaluator(score_threshold=threshold,
                                                                         conventions=conventions),
                                   SpeedEvaluator()])
    evaluation = run_evaluation(samples, evaluator, total=len(image_ids), progress=sys.stderr.isatty())
    for image_id, message in failures:
        print(f"planeseg eval: skipped image {image_id}: {message}", file=sys.stderr)
    if not evaluation.rows:
        raise PlaneSegError("no image could be evaluated")
    report = build_eval_report(evaluation.metrics, images=len(evaluation.rows), meta=meta, failed_images=failures)

    written = []
    if args.out is not None:
        out = Path(args.out)
        write_json_atomic(out / "report.json", report, indent=2)
        write_csv_atomic(out / "per_image.csv", evaluation.rows)
        plot_pr_curves(out / "pr_curve.png", report["pr_curve"], report=report)
        written = [out / "report.json", out / "per_image.csv", out / "pr_curve.png"]
        if args.results is None:
            write_json_atomic(out / "results.json", results_to_json(coco_evaluator.results))
            written.append(out / "results.json")

    if args.json:
        for w in report["warnings"]:
            print(f"planeseg eval: warning: {w}", file=sys.stderr)
        print(json.dumps(report))
    else:
        print(format_eval_table(report))
    for path in written:
        say(f"wrote {path}")
    return 1 if failures else 0
