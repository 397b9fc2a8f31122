HELP = "Train a PlaneSegNet model on COCO plane annotations (one process, or several with torchrun)."
EXAMPLES = """\
  planeseg synth data/synth --count 2000 --seed 0 --size 320x240
  planeseg train planesegnet_lite train.data=data/synth train.out=runs/lite
  planeseg train configs/planesegnet_lite.yaml train.data=data/train train.val_data=data/val train.epochs=30
  planeseg train planesegnet_lite train.data=data/synth train.max_iters=20000 train.lr_steps=[14000,18000]
  planeseg train planesegnet_lite train.data=data/synth train.out=runs/lite --resume      # after a stop / Ctrl-C
  planeseg train planesegnet_lite train.data=data/synth --resume-from runs/a/checkpoints/last.pt train.max_iters=30000
  torchrun --nproc_per_node 4 -m planesegnet train planesegnet_r101 train.data=data/2d3ds train.batch_size=32
Every config key can be set as key=value (see configs/*.yaml and planesegnet/config.py); train.batch_size is the
batch over all processes. Writes OUT/model.safetensors (load it with --model / PlaneSegNet.from_pretrained),
OUT/checkpoints/last.pt, OUT/train_log.csv, OUT/val_log.csv and OUT/config.yaml (OUT = train.out)."""


def add_arguments(p):
    import argparse

    p.add_argument("config", help="config name (planesegnet_lite, planesegnet_r50, ...) or YAML file")
    # REMAINDER: overrides and the options below may come in any order after the config
    p.add_argument("overrides", nargs=argparse.REMAINDER, metavar="key=value",
                   help="config overrides, e.g. train.lr=1e-3 (the options may be mixed in)")
    p.add_argument("--resume", action="store_true", help="continue a stopped run from OUT/checkpoints/last.pt")
    p.add_argument("--resume-from", default=None, metavar="CHECKPOINT", help="continue from this checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar: one log line per train.log_every")


def _split_options(args) -> tuple[list, object, bool]:
    """Pick --resume / --resume-from PATH / --no-progress out of the overrides. -> (overrides, resume, progress)"""
    from ..errors import PlaneSegError

    overrides, resume, progress = [], args.resume_from or bool(args.resume), not args.no_progress
    tokens = list(args.overrides or [])
    while tokens:
        tok = tokens.pop(0)
        if tok == "--resume":
            resume = resume or True
        elif tok == "--resume-from" or tok.startswith("--resume-from="):
            path = tok.split("=", 1)[1] if "=" in tok else (tokens.pop(0) if tokens else "")
            if not path:
                raise PlaneSegError("--resume-from needs a checkpoint path")
            resume = path
        elif tok == "--no-progress":
            progress = False
        elif tok in ("-h", "--help"):
            raise PlaneSegError("--help goes before the config: planeseg train --help")
        elif tok.startswith("-"):
            raise PlaneSegError(f"unknown option {tok} (options: --resume, --resume-from PATH, --no-progress)")
        else:
            overrides.append(tok)
    return overrides, resume, progress


def run(args) -> int:
    from ..config import load_config
    from ..engine.distributed import init_distributed, shutdown
    from ..engine.trainer import Trainer
    from ..errors import PlaneSegError

    overrides, resume, progress = _split_options(args)
    try:
        cfg = load_config(args.config, overrides)
    except (ValueError, FileNotFoundError) as e:
        raise PlaneSegError(str(e)) from None
    ctx = init_distributed(cfg.train.device)
    try:
        result = Trainer(cfg, ctx=ctx, resume=resume, progress=progress).train()
    finally:
        shutdown(ctx)
    if ctx.is_main:
        losses = ", ".join(f"{k} {v:.4f}" for k, v in result.final_losses.items() if k != "grad_norm")
        if result.interrupted:
            print(f"planeseg train: stopped at iteration {result.iterations}; checkpoint {result.checkpoint_path} "
                  f"(continue with --resume)")
            return 130
        print(f"planeseg train: {result.iterations} iterations, {result.images_per_s:.2f} images/s; final losses: "
              f"{losses}; model: {result.model_path}")
    return 0
