HELP = "Predict plane instance masks for an image, a folder, a glob, a video file or a camera."
EXAMPLES = """\
  planeseg predict photo.jpg --out results/
  planeseg predict frames/ --out results/ --model my_model.safetensors --score-threshold 0.4
  planeseg predict 'scans/**/*.png' --out results/ --nms fast
  planeseg predict rgbd/rgb --out results/ --depth rgbd/depth --intrinsics rgbd/intrinsics.json   # + 3D planes
  planeseg predict walk.mp4 --out results/        # -> walk.jsonl (one line per frame) + walk_overlay.mp4
  planeseg predict 0 --out results/ --max-frames 300   # camera 0
Outputs per image: <stem>.json (planes with RLE masks, boxes [x,y,w,h], scores[, plane]), <stem>_labels.png
(uint16, pixel = plane id), <stem>_overlay.jpg, and results.json (COCO results for all images)."""


def add_arguments(p):
    p.add_argument("source", help="image file, folder, glob pattern (quoted), video file, or camera index")
    p.add_argument("--out", required=True, help="output folder (created if missing)")
    p.add_argument("--model", default=None, help="model file (.safetensors) or config name; default: bundled model")
    p.add_argument("--depth", default=None, help="folder of uint16 depth PNGs named like the images (fits 3D planes)")
    p.add_argument("--intrinsics", default=None, help="intrinsics.json {fx, fy, cx, cy, depth_scale} for --depth")
    p.add_argument("--score-threshold", type=float, default=None, help="minimum score (default: the model's)")
    p.add_argument("--nms", choices=["ff", "fast", "greedy", "none"], default=None,
                   help="suppression (default: the model's; ff = Fast Feature NMS)")
    p.add_argument("--runtime", choices=["torch", "onnx"], default="torch")
    p.add_argument("--max-frames", type=int, default=None, help="video/camera: stop after this many frames")
    p.add_argument("--no-progress", action="store_true")


def load_model(name, runtime="torch"):
    import warnings

    from ..api import PlaneSegNet

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = PlaneSegNet.from_pretrained(name, runtime=runtime)
    return model


def untrained_banner(model):
    if getattr(model, "trained", True):
        return None
    return "UNTRAINED MODEL - random heads"


def run(args) -> int:
    from pathlib import Path

    from ..engine.predict import _DepthSource, predict_images, predict_video, resolve_source

    kind, items = resolve_source(args.source)
    depth = _DepthSource(args.depth, args.intrinsics)
    if depth.dir is not None and kind != "images":
        from ..errors import InputError
        raise InputError("--depth works with images, not video or camera input")
    if kind == "images" and len(items) == 1 and Path(args.source).is_file():
        from ..utils.io import read_rgb
        read_rgb(items[0])  # one explicit image: a bad file is the command's error, before the model loads
    model = load_model(args.model, args.runtime)
    if not getattr(model, "trained", True):
        print(f"planeseg predict: note: {model.source} is NOT a trained model (randomly initialised heads); "
              "its planes are meaningless")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    banner = untrained_banner(model)
    if kind == "images":
        report = predict_images(model, items, out, score_threshold=args.score_threshold, nms=args.nms,
                                depth=depth if depth.dir is not None else None, progress=not args.no_progress,
                                banner=banner)
        unit = "images"
    else:
        report = predict_video(model, kind, items[0], out, score_threshold=args.score_threshold, nms=args.nms,
                               progress=not args.no_progress, max_frames=args.max_frames, banner=banner)
        unit = "frames"
    rate = report.done / report.seconds if report.seconds > 0 else 0.0
    print(f"planeseg predict: {report.done} {unit} -> {out}/ ({rate:.1f} {unit}/s)"
          + (f", {len(report.failed)} failed" if report.failed else ""))
    return 1 if report.failed else 0
