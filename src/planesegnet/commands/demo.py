HELP = "Run the bundled model on the bundled sample images; writes overlays + JSON to ./planeseg-demo/."
EXAMPLES = """\
  planeseg demo
  planeseg demo --out /tmp/demo"""


def add_arguments(p):
    p.add_argument("--out", default="planeseg-demo", help="output folder (default: ./planeseg-demo)")


def run(args) -> int:
    from pathlib import Path

    from ..api import ASSETS, BUNDLED_MODEL
    from ..engine.predict import predict_images
    from ..errors import PlaneSegError
    from ..utils.io import list_images
    from .predict import load_model, untrained_banner

    samples = ASSETS / "samples"
    images = list_images(samples) if samples.is_dir() else []
    if not images:
        raise PlaneSegError(f"{samples}: no bundled sample images in this installation")
    model = load_model(None)
    if model.trained:
        print(f"planeseg demo: bundled model {BUNDLED_MODEL.name} ({model.cfg.name}, input "
              f"{model.cfg.input.width}x{model.cfg.input.height})")
    else:
        print("planeseg demo: NOTE: no trained model is bundled yet, so this demo runs a RANDOMLY INITIALISED lite "
              "model (ImageNet backbone, random heads). The pipeline and output files are real; the planes are not.")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report = predict_images(model, images, out, banner=untrained_banner(model))
    print(f"planeseg demo: {report.done} images -> {out.resolve()}/ (*_overlay.jpg to look at, *.json for the "
          f"planes, results.json in COCO format)")
    return 1 if report.failed else 0
