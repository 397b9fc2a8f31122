HELP = "Export a model to ONNX (one file, fixed input size), optionally int8-quantised, checked against torch."
EXAMPLES = """\
  planeseg export --model my_model.safetensors --out model.onnx
  planeseg export --model my_model.safetensors --out model_256.onnx --size 256x192
  planeseg export --model my_model.safetensors --out model_int8.onnx --int8 --calibration frames/
  planeseg export --model planesegnet_r50 --out r50.onnx --size 128x96 model.backbone.pretrained=null
The graph takes one (1, 3, H, W) float32 image normalised like PlaneSegNet.preprocess and returns
(box_deltas, class_logits, coefficients, prototypes); suppression and mask assembly run after it in the same code as
the torch runtime. The model config is stored in the file's metadata, so the .onnx file alone is a model:
  python -c "from planesegnet.engine.onnx_runtime import OnnxPlaneSegNet; m = OnnxPlaneSegNet.from_file('model.onnx')"
--int8: static quantisation (onnxruntime, QDQ, per-channel) calibrated on your images; ~2.4x faster on CPUs with
VNNI, 1.4-1.6x on AVX2-only ones (measured). The printed check shows what it costs against the fp32 network."""


def add_arguments(p):
    p.add_argument("--model", default=None, help="model file (.safetensors) or config name; default: bundled model")
    p.add_argument("--out", required=True, help="output .onnx file (written atomically, weights inside)")
    p.add_argument("--size", default=None, help="WxH fixed input size (default: the model's)")
    p.add_argument("--opset", type=int, default=None, help="ONNX opset (default 18; at least 16)")
    p.add_argument("--int8", action="store_true", help="static int8 quantisation (needs --calibration)")
    p.add_argument("--calibration", default=None, help="folder of images like those the model will see (--int8)")
    p.add_argument("--calibration-count", type=int, default=32, help="at most this many calibration images")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime-vs-torch check after export")
    p.add_argument("overrides", nargs="*", help="model.key=value overrides, e.g. model.backbone.pretrained=null")


def _calibration_inputs(model, folder, count):
    from pathlib import Path

    from ..errors import InputError, PlaneSegError
    from ..utils.io import list_images, read_rgb

    if folder is None:
        raise PlaneSegError("--int8 needs --calibration DIR (a folder of images like those the model will see)")
    if not Path(folder).is_dir():
        raise InputError(f"{folder}: no such calibration folder")
    paths = list_images(folder)[: max(1, count)]
    if not paths:
        raise InputError(f"{folder}: the calibration folder contains no images")
    inputs = []
    for path in paths:
        x, _ = model.preprocess([read_rgb(path)])
        inputs.append(x.contiguous().numpy())
    return inputs


def check_against_torch(model, onnx_path, *, seed: int = 1) -> dict:
    """Run torch and onnxruntime on one random image unlike the export's zero input; -> per output max |Δ| and the
    largest |Δ| relative to that output's largest magnitude."""
    import numpy as np

    from ..engine.export import OUTPUT_NAMES
    from ..engine.onnx_runtime import OnnxPlaneSegNet

    onnx_model = OnnxPlaneSegNet.from_file(onnx_path)
    h, w = model.input_size
    rgb = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    x, _ = model.preprocess([rgb])
    ref = model.forward(x)
    got = onnx_model.forward(x)
    report = {}
    for name, a, b in zip(OUTPUT_NAMES, ref, got):
        diff = float((a.float() - b.float()).abs().max())
        report[name] = {"max_abs": diff, "relative": diff / max(float(a.abs().max()), 1e-12)}
    report["worst_relative"] = max(v["relative"] for v in report.values() if isinstance(v, dict))
    return report


def run(args) -> int:
    import tempfile
    from pathlib import Path

    from ..engine.export import DEFAULT_OPSET, export_onnx, quantize_int8
    from ..errors import PlaneSegError
    from ._args import load_sized_model

    opset = args.opset or DEFAULT_OPSET
    if opset < 16:
        raise PlaneSegError(f"--opset {opset}: at least 16 is needed (GridSample for deformable convolutions)")
    out = Path(args.out)
    if out.suffix.lower() != ".onnx":
        raise PlaneSegError(f"--out {out}: the output file must end in .onnx")
    if args.int8 and args.calibration is None:
        raise PlaneSegError("--int8 needs --calibration DIR (a folder of images like those the model will see)")
    if args.int8 and not Path(args.calibration).is_dir():
        raise PlaneSegError(f"--calibration {args.calibration}: no such folder")
    model = load_sized_model(args.model, size=args.size, overrides=args.overrides)
    if not model.trained:
        print(f"planeseg export: note: {model.source} is NOT a trained model (randomly initialised heads)")
    if args.int8:
        calibration = _calibration_inputs(model, args.calibration, args.calibration_count)
        with tempfile.TemporaryDirectory(dir=out.parent if out.parent.is_dir() else None) as tmp:
            info = export_onnx(model, Path(tmp) / "fp32.onnx", opset=opset)
            quantize_int8(info.path, out, calibration)
        kind = f"int8 (calibrated on {len(calibration)} images)"
    else:
        info = export_onnx(model, out, opset=opset)
        kind = "fp32"
    size_mb = out.stat().st_size / 1e6
    print(f"planeseg export: {model.cfg.name} at {info.size[0]}x{info.size[1]} -> {out} ({kind}, {size_mb:.1f} MB, "
          f"opset {opset}, {info.gflop:.2f} GFLOP, {info.num_anchors} anchors)")
    if not args.no_check:
        report = check_against_torch(model, out)
        parts = ", ".join(f"{k} {v['max_abs']:.2g}" for k, v in report.items() if isinstance(v, dict))
        print(f"planeseg export: onnxruntime vs torch on a random image: max |diff| {parts} "
              f"(worst relative {report['worst_relative']:.2g})")
        if not args.int8 and report["worst_relative"] > 1e-3:
            out.unlink()  # an unfaithful graph must not be mistaken for the model
            raise PlaneSegError(f"{out}: onnxruntime's outputs differ from torch's by up to "
                                f"{report['worst_relative']:.2g} of their magnitude; the export is not faithful")
    return 0
