"""The training loop: one process or several (torchrun, DDP), CPU or CUDA.

    cfg = load_config("planesegnet_lite", ["train.data=data/synth", "train.out=runs/lite"])
    result = Trainer(cfg).train()          # -> runs/lite/model.safetensors (+ checkpoints, CSV logs)
    result = Trainer(cfg, resume=True).train()   # continue from runs/lite/checkpoints/last.pt

What it does, in order of a step: learning rate from the iteration (linear warm-up, then steps), anchor matching
(before the forward pass: it needs only the targets), one small all-reduce of [positives, images, stop flags] so
every process normalises by the same N_pos and stops at the same step, forward (autocast fp16 on CUDA with
``train.amp``), the named losses weighted by (1, α, β, semantic_weight), a guard that skips the step on every
process when the loss is not finite (and stops with a message after ``train.max_nonfinite_steps`` in a row),
backward, gradient clipping (the norm is logged; a non-finite norm also skips), the optimiser step.

Output folder (``train.out``): ``config.yaml`` (the resolved config), ``train_log.csv`` (every ``log_every``
iterations), ``val_log.csv`` (validation AP), ``checkpoints/last.pt`` (atomic; optimiser, scaler, iteration, RNG
states; tensors and plain values only, read with ``torch.load(weights_only=True)``), ``model.safetensors`` (the
final model: ``PlaneSegNet.save`` with data path, seed, iterations and final losses as metadata),
``model_best.safetensors`` (best validation mask AP50), ``tensorboard/`` (only if tensorboard is installed).

Reproducibility: the model is initialised from ``train.seed``; the data order is a function of (seed, epoch) and
each sample's augmentation of (seed, epoch, index) (see ``EpochBatchSampler``, ``PlaneDataset``); the mask-subset
draw of the loss of (seed, iteration, rank). A resumed run therefore continues exactly where the interrupted one
was; the torch / Python RNG states are saved as well for anything else that draws from them. ``train.data`` as a
list of datasets with weights is a mixture (``data.mixture``): each sample's dataset is drawn by weight
(``MixtureBatchSampler``, a pure function of (seed, epoch) as well), and the log counts the draws per dataset.
"""
from __future__ import annotations

import json
import math
import random
import signal
import sys
import time
from collections import Counter
from contextlib import nullcontext
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np
import torch
import yaml
from tqdm import tqdm

from ..config import Config, from_dict, to_dict
from ..data.coco import PlaneDataset, resolve_annotations
from ..data.collate import Batch, collate
from ..data.mixture import MixtureDataset, data_sources
from ..errors import PlaneSegError
from ..losses import LOSS_NAMES, compute_losses, loss_weights, match_batch, weighted_sum
from ..model.network import PlaneSegModel, build_model
from ..utils.io import atomic_path, write_bytes_atomic
from .distributed import DistContext, all_reduce_sum, barrier, resolve_device
from .metrics_log import CSVLog, TensorBoardLog
from .sampler import EpochBatchSampler, MixtureBatchSampler
from .schedule import OPTIMIZERS, build_optimizer, learning_rate

CHECKPOINT_FORMAT = "planesegnet-train-checkpoint/1"
#: train.* keys that may differ when resuming (they change how long or how verbosely, not what is learnt)
RESUMABLE_CHANGES = {"out", "epochs", "max_iters", "workers", "val_every", "val_max_images", "checkpoint_every",
                     "log_every", "tensorboard", "device", "val_data", "val_images", "max_nonfinite_steps"}


@dataclass
class TrainResult:
    """What a run produced. ``final_losses``: mean of each named loss (and "total") over the last log window;
    ``validation``: the last validation metrics (percentages, as ``planeseg eval``); ``images_per_s``: training
    throughput over all processes after the first ``warmup`` steps; ``peak_memory_mb``: CUDA max allocated or the
    CPU process's peak RSS."""
    out_dir: Path
    model_path: Optional[Path]
    checkpoint_path: Optional[Path]
    iterations: int
    epochs_completed: int
    final_losses: dict = field(default_factory=dict)
    validation: dict = field(default_factory=dict)
    images_per_s: float = 0.0
    peak_memory_mb: float = 0.0
    interrupted: bool = False
    skipped_steps: int = 0
    skipped_images: int = 0
    device: str = "cpu"


def _worker_init(_worker_id: int) -> None:
    # each DataLoader worker decodes/augments one sample at a time: extra threads would only fight the trainer
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2 ** 20
    try:
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    except (ImportError, OSError):
        return 0.0


def _unwrap(model: torch.nn.Module) -> PlaneSegModel:
    return model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model


class Trainer:
    """Train ``cfg.model`` on ``cfg.train.data`` as ``cfg.train`` says.

    Args:
        cfg: the full Config (model + train).
        ctx: this process's place among several (``init_distributed``); default: one process on train.device.
        resume: True (``OUT/checkpoints/last.pt``), a checkpoint path, or None/False (start afresh).
        progress: show a tqdm bar (rank 0); without it a line is printed every ``log_every`` iterations.
        stop_at_iter: stop (with a checkpoint, as on Ctrl-C) once this iteration is reached; for tests/schedulers.
        log: where one-line messages go (rank 0 only).
    """

    def __init__(self, cfg: Config, *, ctx: Optional[DistContext] = None, resume: Union[bool, str, Path, None] = None,
                 progress: bool = True, stop_at_iter: Optional[int] = None, log: Callable[[str], None] = None):
        self.cfg = cfg
        self.tc = tc = cfg.train
        self.ctx = ctx or DistContext(device=resolve_device(tc.device))
        self.device = self.ctx.device
        self.progress = progress and self.ctx.is_main
        self.stop_at_iter = stop_at_iter
        self._log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.out = Path(tc.out)
        self.resume = resume
        if not tc.data:
            raise PlaneSegError("train.data is not set: give the dataset folder (planeseg synth / planeseg label "
                                "output) or its annotations.json, e.g. train.data=data/synth")
        if not isinstance(tc.data, str):
            data_sources(tc.data, tc.images)  # each entry's files exist: an error names the entry, before any work
        if tc.optimizer not in OPTIMIZERS:
            raise PlaneSegError(f"train.optimizer={tc.optimizer!r}: expected one of {', '.join(OPTIMIZERS)}")
        if tc.batch_size < 1 or tc.batch_size % self.ctx.world_size:
            raise PlaneSegError(f"train.batch_size={tc.batch_size} must be a positive multiple of the number of "
                                f"processes ({self.ctx.world_size}); it is the batch over all of them")
        if tc.on_bad_data not in ("skip", "raise"):
            raise PlaneSegError(f"train.on_bad_data={tc.on_bad_data!r}: expected skip or raise")
        self.use_amp = bool(tc.amp and self.device.type == "cuda")
        self._stop_requested = False
        self._skip_messages = 0

    # ------------------------------------------------------------------ messages
    def info(self, msg: str) -> None:
        if self.ctx.is_main:
            if self.progress:
                tqdm.write(msg, file=sys.stderr)
            else:
                self._log(msg)

    # ------------------------------------------------------------------ building blocks
    def _dataset(self, path: str, images: str, *, augment: bool) -> PlaneDataset:
        m = self.cfg.model
        aug = self.tc.augment if (augment and self.tc.augment.enabled) else None
        return PlaneDataset.from_path(path, images_dir=images or None, input_size=(m.input.height, m.input.width),
                                      augment=aug, mean=m.input.mean, std=m.input.std, seed=self.tc.seed,
                                      on_error=self.tc.on_bad_data, min_instance_area_px=self.tc.min_instance_area_px,
                                      mask_background=self.tc.loss.mask_background if augment else ())

    def _training_data(self) -> tuple:
        """-> (dataset, sampler): one dataset in a fixed-size epoch order (train.data a path), or a mixture drawn
        by weight (train.data a list; ``data.mixture``, ``MixtureBatchSampler``)."""
        tc, ctx = self.tc, self.ctx
        if isinstance(tc.data, str):
            dataset = self._dataset(tc.data, tc.images, augment=True)
            self.info(dataset.report.summary())
            self._check_mask_background([dataset])
            return dataset, EpochBatchSampler(len(dataset), global_batch_size=tc.batch_size, rank=ctx.rank,
                                              world_size=ctx.world_size, seed=tc.seed)
        sources = data_sources(tc.data, tc.images)
        dataset = MixtureDataset([self._dataset(s.annotations, s.images, augment=True) for s in sources], sources)
        self.info(dataset.summary())
        self._check_mask_background(dataset.datasets)
        return dataset, MixtureBatchSampler(dataset.sizes, dataset.weights, global_batch_size=tc.batch_size,
                                            rank=ctx.rank, world_size=ctx.world_size, seed=tc.seed)

    def _check_mask_background(self, datasets) -> None:
        """train.loss.mask_background must name kinds of ignore region that the training data has (a misspelt kind
        would silently change nothing)."""
        wanted = self.tc.loss.mask_background
        if not wanted:
            return
        found = Counter()
        for d in datasets:
            found.update(d.report.ignore_kinds)
        missing = [k for k in wanted if not found.get(k)]
        if missing:
            have = ", ".join(f"{k or '(unnamed)'} {n}" for k, n in sorted(found.items())) or "none"
            raise PlaneSegError(f"train.loss.mask_background: no ignore region of kind {missing[0]!r} in the training "
                                f"data (its iscrowd annotations' \"ignore\" kinds: {have})")
        self.info("train.loss.mask_background: " + ", ".join(f"{k} ({found[k]} regions)" for k in wanted)
                  + " are background in the mask loss")

    def _data_metadata(self, steps: int):
        """The model file's record of its training data: the path, or per dataset its files, weight and draws."""
        if isinstance(self.tc.data, str):
            return str(Path(self.tc.data).resolve())
        drawn = self._sampler.drawn_counts(steps).tolist()
        return [{"name": s.name, "annotations": str(Path(s.annotations).resolve()),
                 "images": str(Path(s.images).resolve()) if s.images else "", "weight": s.weight, "drawn": n}
                for s, n in zip(self._train_set.sources, drawn)]

    def _build_model(self) -> torch.nn.Module:
        torch.manual_seed(self.tc.seed)
        net = build_model(self.cfg.model).to(self.device).train()
        net = net.to(memory_format=torch.channels_last)
        per_process = self.tc.batch_size // self.ctx.world_size
        if not self.cfg.model.backbone.frozen_bn:
            if self.ctx.distributed and self.device.type == "cuda":
                net = torch.nn.SyncBatchNorm.convert_sync_batchnorm(net)
            elif per_process < 8:
                self.info(f"note: BatchNorm is trained with {per_process} images per process; batch statistics "
                          "that small are noisy (model.backbone.frozen_bn=true keeps the ImageNet ones)")
        if self.tc.init:
            self._init_from(net, self.tc.init)
        children = dict(net.named_children())
        for name in self.tc.freeze:
            part = children.get(str(name))
            if part is None:
                raise PlaneSegError(f"train.freeze: {name!r} is not a module of this network "
                                    f"({', '.join(children)})")
            for p in part.parameters():
                p.requires_grad_(False)
        if self.tc.freeze:
            trainable = sum(p.numel() for p in net.parameters() if p.requires_grad)
            self.info(f"train.freeze={list(self.tc.freeze)}: {trainable:,} parameters trained")
            if trainable == 0:
                raise PlaneSegError("train.freeze leaves no parameter to train")
        return net

    def _init_from(self, net: torch.nn.Module, path: str) -> None:
        """Load the tensors of model file ``path`` whose names and shapes match ``net``'s (train.init)."""
        from ..model.checkpoint import read_model_file

        _, state, _ = read_model_file(path)
        own = net.state_dict()
        matched = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape}
        fresh = sorted(k for k in own if k not in matched and not k.endswith("num_batches_tracked"))
        unused = sorted(k for k in state if k not in matched)
        net.load_state_dict(matched, strict=False)
        self.info(f"train.init={path}: {len(matched)} tensors loaded, {len(fresh)} new"
                  + (f" ({', '.join(fresh[:6])}{', ...' if len(fresh) > 6 else ''})" if fresh else "")
                  + (f", {len(unused)} of the file unused ({', '.join(unused[:4])}{', ...' if len(unused) > 4 else ''})"
                     if unused else ""))
        if not matched:
            raise PlaneSegError(f"train.init={path}: no tensor of that model file fits this configuration")

    def _wrap(self, net: torch.nn.Module) -> torch.nn.Module:
        if not self.ctx.distributed:
            return net
        return torch.nn.parallel.DistributedDataParallel(
            net, device_ids=[self.device.index] if self.device.type == "cuda" else None,
            # frozen BatchNorm buffers never change: nothing to broadcast before each forward
            broadcast_buffers=not self.cfg.model.backbone.frozen_bn)

    def _loader(self, dataset: PlaneDataset, sampler: EpochBatchSampler) -> torch.utils.data.DataLoader:
        workers = max(0, int(self.tc.workers))
        m = self.cfg.model.input
        context = None
        if workers > 0:
            # not fork: a forked worker inherits the parent's OpenCV / OpenMP thread pools mid-flight and can hang
            # (seen with OpenCV after `planeseg synth` in the same process); forkserver starts workers clean
            import multiprocessing

            context = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
        return torch.utils.data.DataLoader(
            dataset, batch_sampler=sampler, num_workers=workers,
            collate_fn=partial(collate, input_size=(m.height, m.width)),
            pin_memory=self.device.type == "cuda", persistent_workers=workers > 0,
            worker_init_fn=_worker_init if workers > 0 else None, prefetch_factor=2 if workers > 0 else None,
            multiprocessing_context=context)

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_path(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    def _save_checkpoint(self, net, optimizer, scaler, *, step: int, epoch: int, state: dict) -> Optional[Path]:
        if not self.ctx.is_main:
            return None
        ckpt = {
            "format": CHECKPOINT_FORMAT,
            "config": json.dumps(to_dict(self.cfg)),
            "model": _unwrap(net).state_dict(),
            "optimizer": optimizer.state_dict(),
            "scaler": scaler.state_dict(),
            "step": int(step),
            "epoch": int(epoch),
            "rng_torch": torch.get_rng_state(),
            "rng_python": random.getstate(),
            "world_size": self.ctx.world_size,
            **state,
        }
        if self.device.type == "cuda":
            ckpt["rng_cuda"] = torch.cuda.get_rng_state(self.device)
        path = self.checkpoint_path()
        with atomic_path(path) as tmp:
            torch.save(ckpt, tmp)
        return path

    def _resume_path(self) -> Optional[Path]:
        if not self.resume:
            return None
        path = self.checkpoint_path() if self.resume is True or self.resume == "auto" else Path(self.resume)
        if not path.is_file():
            raise PlaneSegError(f"--resume: no checkpoint at {path} (a run writes OUT/checkpoints/last.pt; "
                                "give its path or the same train.out)")
        return path

    def _load_checkpoint(self, path: Path) -> dict:
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # truncated file, not a checkpoint, unsafe pickle
            raise PlaneSegError(f"{path}: not a readable training checkpoint ({e.__class__.__name__}: "
                                f"{str(e).splitlines()[0] if str(e) else ''})") from None
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            raise PlaneSegError(f"{path}: not a PlaneSegNet training checkpoint")
        saved = _with_defaults(json.loads(ckpt["config"]))
        now = to_dict(self.cfg)
        if saved["model"] != now["model"]:
            diff = sorted(k for k in now["model"] if saved["model"].get(k) != now["model"][k])
            raise PlaneSegError(f"{path}: the checkpoint was trained with another model config "
                                f"(differs in model.{', model.'.join(diff)}); resume with the same config")
        changed = sorted(k for k in now["train"] if saved["train"].get(k) != now["train"][k])
        unsafe = [k for k in changed if k not in RESUMABLE_CHANGES]
        if unsafe:
            self.info(f"note: resuming with changed train.{', train.'.join(unsafe)}: the run is no longer the "
                      "continuation of the interrupted one")
        return ckpt

    # ------------------------------------------------------------------ validation
    def _validation_set(self):
        if not self.tc.val_data:
            return None
        from ..evaluation.coco import GroundTruth

        ann, folder = resolve_annotations(self.tc.val_data)
        gt = GroundTruth.load(ann)
        ids = [img.id for img in gt.images]
        if self.tc.val_max_images > 0:
            ids = ids[:self.tc.val_max_images]
        return gt, Path(self.tc.val_images) if self.tc.val_images else folder, ids

    def validate(self, net: torch.nn.Module, val) -> dict:
        """Box and mask AP (COCOeval, percentages) of the current weights on the validation set (rank 0 runs it,
        the others wait). Returns {} on other ranks."""
        metrics = {}
        if self.ctx.is_main and val is not None:
            from ..api import PlaneSegNet
            from ..evaluation.evaluator import COCOEvaluator, model_samples, run_evaluation

            gt, images_dir, ids = val
            model = _unwrap(net)
            wrapper = PlaneSegNet(model, self.cfg.model, device=self.device, trained=True)
            failures: list = []
            try:
                samples = model_samples(gt, wrapper, images_dir=images_dir, image_ids=ids, candidate_threshold=0.0,
                                        failures=failures)
                run = run_evaluation(samples, COCOEvaluator(gt), total=len(ids), progress=self.progress)
            finally:
                model.train()
            for kind in ("box", "mask"):
                for name in ("AP50", "AP", "AP75"):
                    value = run.metrics[kind].get(name)
                    metrics[f"{kind}_{name}"] = float("nan") if value is None else float(value)
            metrics["val_images"] = len(ids) - len(failures)
            if failures:
                self.info(f"validation: {len(failures)} unreadable images skipped, e.g. {failures[0][1]}")
        barrier(self.ctx)
        return metrics

    def _save_model(self, net, path: Path, metadata: dict) -> Path:
        from ..api import PlaneSegNet

        model = _unwrap(net)
        was_training = model.training
        try:
            return PlaneSegNet(model, self.cfg.model, device=self.device, trained=True).save(path, metadata=metadata)
        finally:
            model.train(was_training)

    # ------------------------------------------------------------------ the loop
    def train(self) -> TrainResult:
        tc, ctx = self.tc, self.ctx
        self._last_window = {}
        # denormal floats (tiny activations and gradients of a trained network, e.g. the bundled model as
        # train.init) make x86 convolutions 10-30x slower; flushing them to 0 changes nothing measurable
        torch.set_flush_denormal(True)
        if tc.deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
            torch.backends.cudnn.benchmark = False
        elif self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True
        random.seed(tc.seed)

        dataset, sampler = self._training_data()
        self._train_set, self._sampler = dataset, sampler
        mixture = dataset if isinstance(dataset, MixtureDataset) else None
        ipe = sampler.batches_per_epoch
        if ipe == 0:
            raise PlaneSegError(f"{tc.data if mixture is None else 'train.data'}: {len(dataset)} usable images, "
                                f"fewer than one batch of train.batch_size={tc.batch_size}")
        total_iters = tc.max_iters if tc.max_iters > 0 else tc.epochs * ipe
        val = self._validation_set()

        net = self._build_model()
        optimizer = build_optimizer(net, name=tc.optimizer, lr=tc.lr, momentum=tc.momentum,
                                    weight_decay=tc.weight_decay)
        scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp)
        step, state = 0, {"best_mask_AP50": -1.0, "skipped_images": 0, "skipped_steps": 0, "nonfinite_run": 0}
        resume_path = self._resume_path()
        if resume_path is not None:
            ckpt = self._load_checkpoint(resume_path)
            _unwrap(net).load_state_dict(ckpt["model"])
            optimizer.load_state_dict(ckpt["optimizer"])
            scaler.load_state_dict(ckpt["scaler"])
            step = int(ckpt["step"])
            torch.set_rng_state(ckpt["rng_torch"])
            random.setstate(ckpt["rng_python"])
            if "rng_cuda" in ckpt and self.device.type == "cuda":
                torch.cuda.set_rng_state(ckpt["rng_cuda"], self.device)
            for k in state:
                state[k] = type(state[k])(ckpt.get(k, state[k]))
            if int(ckpt.get("world_size", 1)) != ctx.world_size:
                self.info(f"note: resuming a {ckpt.get('world_size')}-process run with {ctx.world_size} processes")
            self.info(f"resumed from {resume_path} at iteration {step}/{total_iters}")
        start_step = step
        model = self._wrap(net)
        loader = self._loader(dataset, sampler)
        weights = loss_weights(tc.loss)

        train_log = val_log = tb = None
        if ctx.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(self.out / "config.yaml", yaml.safe_dump(to_dict(self.cfg), sort_keys=False).encode())
            train_log = CSVLog(self.out / "train_log.csv")
            val_log = CSVLog(self.out / "val_log.csv")
            for log in (train_log, val_log):
                log.truncate_after(step)
            tb = TensorBoardLog(self.out / "tensorboard", enabled=tc.tensorboard)

        # Ctrl-C (every process gets it under torchrun) asks for a stop at the end of the step, agreed on by all
        previous_handler = None
        try:
            previous_handler = signal.signal(signal.SIGINT, self._on_sigint)
        except ValueError:  # not the main thread: no Ctrl-C handling
            previous_handler = None

        bar = tqdm(total=total_iters, initial=step, unit="it", desc="train", file=sys.stderr, dynamic_ncols=True,
                   disable=not self.progress)
        window: dict[str, list] = {}
        images_done, timed_s, warm_steps = 0, 0.0, 2
        last_val: dict = {}
        last_val_step = -1
        interrupted = False
        epoch = step // ipe
        ckpt_path = None
        try:
            while step < total_iters and not interrupted:
                sampler.set_epoch(epoch, start_batch=step - epoch * ipe)
                t_data = time.perf_counter()
                for batch in loader:
                    t_start = time.perf_counter()
                    data_s = t_start - t_data
                    result = self._train_step(model, optimizer, scaler, batch, step, weights)
                    step += 1
                    state["skipped_images"] += result["skipped_images"]
                    if result.get("stop"):
                        interrupted = True
                    step_s = time.perf_counter() - t_data
                    if step > start_step + warm_steps:  # the first steps pay for allocation and warm-up
                        images_done += result["images"]
                        timed_s += step_s
                    if result["status"] == "ok":
                        state["nonfinite_run"] = 0
                        for k, v in result["losses"].items():
                            window.setdefault(k, []).append(v)
                    elif result["status"] == "nonfinite":
                        state["skipped_steps"] += 1
                        state["nonfinite_run"] += 1
                        self.info(f"iteration {step}: {result['reason']}; step skipped "
                                  f"({state['nonfinite_run']} in a row)")
                        if state["nonfinite_run"] >= tc.max_nonfinite_steps:
                            raise PlaneSegError(
                                f"training stopped at iteration {step}: the {result['reason']} in "
                                f"{state['nonfinite_run']} consecutive steps (train.max_nonfinite_steps="
                                f"{tc.max_nonfinite_steps}); lower train.lr, check train.grad_clip and the data. "
                                f"The last good checkpoint is {self.checkpoint_path()}")
                    else:
                        state["skipped_steps"] += 1
                    rate = images_done / timed_s if timed_s > 0 else result["images"] / max(step_s, 1e-9)
                    if self.progress and result["status"] == "ok":
                        shown = {k: f"{v:.3f}" for k, v in result["losses"].items() if k != "grad_norm"}
                        shown["lr"] = f"{result['lr']:.2e}"
                        shown["img/s"] = f"{rate:.2f}"
                        bar.set_postfix(shown, refresh=False)
                    bar.update(1)
                    if step % tc.log_every == 0 or step == total_iters:
                        row = {"iter": step, "epoch": round(step / ipe, 4), "lr": result["lr"],
                               **{k: float(np.mean(v)) for k, v in window.items()},
                               "images_per_s": rate, "data_s": data_s, "step_s": step_s,
                               "skipped_steps": state["skipped_steps"], "skipped_images": state["skipped_images"]}
                        if mixture is not None:  # samples drawn so far from each dataset, all processes together
                            row.update({f"drawn_{name}": int(n) for name, n in
                                        zip(mixture.names, sampler.drawn_counts(step))})
                        self._last_window = {k: float(np.mean(v)) for k, v in window.items()}
                        window = {}
                        if ctx.is_main:
                            train_log.write(row)
                            tb.write("train", row, step)
                            if not self.progress:
                                self._log(_format_row(row, total_iters))
                    if tc.checkpoint_every > 0 and step % tc.checkpoint_every == 0 and step < total_iters:
                        ckpt_path = self._save_checkpoint(model, optimizer, scaler, step=step, epoch=epoch,
                                                          state=state)
                    if self.stop_at_iter is not None and step >= self.stop_at_iter:
                        interrupted = True
                    if interrupted or step >= total_iters:
                        break
                    t_data = time.perf_counter()
                epoch_done = step == (epoch + 1) * ipe
                if (epoch_done and tc.checkpoint_every == 0) or interrupted or step >= total_iters:
                    ckpt_path = self._save_checkpoint(model, optimizer, scaler, step=step,
                                                      epoch=epoch + int(epoch_done), state=state)
                    barrier(ctx)
                if epoch_done and not interrupted and val is not None and (
                        (tc.val_every > 0 and (epoch + 1) % tc.val_every == 0) or step >= total_iters):
                    last_val = self._run_validation(model, val, step, epoch + 1, val_log, tb, state)
                    last_val_step = step
                    if state["best_mask_AP50"] == last_val.get("mask_AP50") and ctx.is_main:
                        # the checkpoint must know the best so far, or a resumed run would overwrite the best model
                        ckpt_path = self._save_checkpoint(model, optimizer, scaler, step=step, epoch=epoch + 1,
                                                          state=state)
                    barrier(ctx)
                if epoch_done:
                    epoch += 1
            if not interrupted and val is not None and last_val_step != step:
                # max_iters ended mid-epoch: validate the final weights once
                last_val = self._run_validation(model, val, step, step / ipe, val_log, tb, state)
        finally:
            bar.close()
            if previous_handler is not None:
                signal.signal(signal.SIGINT, previous_handler)
            if tb is not None:
                tb.close()

        final_losses = self._last_window or {k: float(np.mean(v)) for k, v in window.items()}
        model_path = None
        if not interrupted and ctx.is_main:
            metadata = {
                "data": self._data_metadata(step),
                "val_data": str(Path(tc.val_data).resolve()) if tc.val_data else "",
                "seed": tc.seed, "iterations": step, "epochs": round(step / ipe, 4),
                "batch_size": tc.batch_size, "processes": ctx.world_size,
                "final_losses": final_losses, "validation": last_val,
                "train_config": to_dict(tc),
            }
            model_path = self._save_model(model, self.out / "model.safetensors", _json_safe(metadata))
            self.info(f"model written to {model_path}")
        elif interrupted:
            self.info(f"stopped at iteration {step}/{total_iters}; continue with --resume ({ckpt_path})")
        if mixture is not None:
            drawn = sampler.drawn_counts(step)
            self.info("samples drawn per dataset: " + ", ".join(
                f"{name} {int(n)} ({100 * n / max(drawn.sum(), 1):.1f} %)" for name, n in zip(mixture.names, drawn)))
        barrier(ctx)
        return TrainResult(out_dir=self.out, model_path=model_path, checkpoint_path=ckpt_path, iterations=step,
                           epochs_completed=step // ipe, final_losses=final_losses, validation=last_val,
                           images_per_s=images_done / timed_s if timed_s > 0 else 0.0,
                           peak_memory_mb=peak_memory_mb(self.device), interrupted=interrupted,
                           skipped_steps=state["skipped_steps"], skipped_images=state["skipped_images"],
                           device=str(self.device))

    def _run_validation(self, model, val, step, epoch, val_log, tb, state) -> dict:
        metrics = self.validate(model, val)
        if self.ctx.is_main and metrics:
            row = {"iter": step, "epoch": epoch, **metrics}
            val_log.write(row)
            tb.write("val", metrics, step)
            self.info(f"validation at iteration {step}: mask AP50 {metrics['mask_AP50']:.1f}, "
                      f"box AP50 {metrics['box_AP50']:.1f} ({metrics['val_images']} images)")
            ap = metrics.get("mask_AP50", float("nan"))
            if math.isfinite(ap) and ap > state["best_mask_AP50"]:
                state["best_mask_AP50"] = ap
                self._save_model(model, self.out / "model_best.safetensors",
                                 _json_safe({"data": self._data_metadata(step), "seed": self.tc.seed,
                                             "iterations": step, "validation": metrics}))
        return metrics

    def _on_sigint(self, signum, frame) -> None:
        if self._stop_requested:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt
        self._stop_requested = True
        self.info("interrupt: finishing this step, writing a checkpoint (Ctrl-C again to abort)")

    def _train_step(self, model, optimizer, scaler, batch: Batch, step: int, weights: dict) -> dict:
        tc, ctx = self.tc, self.ctx
        net = _unwrap(model)
        lr = learning_rate(step, base_lr=tc.lr, warmup_iters=tc.warmup_iters, warmup_factor=tc.warmup_factor,
                           steps=tc.lr_steps, gamma=tc.gamma)
        for group in optimizer.param_groups:
            group["lr"] = lr
        skipped_images = len(batch.skipped)
        if skipped_images and ctx.is_main:
            for msg in batch.skipped:
                self._skip_messages += 1
                if self._skip_messages <= 10:
                    self.info(f"skipped unreadable image {msg}"
                              + (" (further ones are only counted)" if self._skip_messages == 10 else ""))
        batch = batch.to(self.device, non_blocking=True)
        h, w = batch.images.shape[-2:]
        anchors = net.anchors(h, w, device=self.device)
        matched = match_batch([t.boxes for t in batch.targets], anchors, pos_iou=tc.loss.pos_iou,
                              neg_iou=tc.loss.neg_iou, ignore_masks=[t.ignore for t in batch.targets],
                              ignore_ioa=tc.loss.ignore_ioa)
        # one small all-reduce before the forward: N_pos over all processes, images, empty batches, stop requests
        flags = torch.tensor([float((matched >= 0).sum()), float(len(batch)), float(len(batch) == 0),
                              float(self._stop_requested)], dtype=torch.float64, device=self.device)
        flags = all_reduce_sum(flags, ctx).tolist()
        num_positives, images, empty, stop = flags[0] / ctx.world_size, int(flags[1]), flags[2] > 0, flags[3] > 0
        base = {"lr": lr, "images": images, "skipped_images": skipped_images, "stop": stop}
        if empty:
            optimizer.zero_grad(set_to_none=True)
            return {**base, "status": "empty"}
        autocast = torch.autocast("cuda", dtype=torch.float16) if self.use_amp else nullcontext()
        with autocast:
            out = model(batch.images)
        generator = torch.Generator().manual_seed(int(tc.seed) * 1_000_003 + step * 131 + ctx.rank)
        losses = compute_losses(out, batch.targets, matched, anchors, proto_stride=net.proto_stride,
                                negpos_ratio=tc.loss.negpos_ratio, masks_to_train=tc.loss.masks_to_train,
                                num_positives=num_positives, generator=generator,
                                dice=tc.loss.dice_weight > 0, maskiou_head=getattr(net, "maskiou", None))
        total = weighted_sum(losses, weights)
        finite = torch.isfinite(total).to(torch.float64).reshape(1)
        finite = all_reduce_sum(finite, ctx)
        if float(finite) < ctx.world_size:
            optimizer.zero_grad(set_to_none=True)
            values = {k: float(v.detach()) for k, v in losses.items()}
            return {**base, "status": "nonfinite", "reason": f"loss was not finite ({_fmt_losses(values)})"}
        scaler.scale(total).backward()
        scaler.unscale_(optimizer)
        params = [p for p in model.parameters() if p.grad is not None]
        grad_norm = torch.nn.utils.clip_grad_norm_(params, tc.grad_clip if tc.grad_clip > 0 else float("inf"))
        values = torch.stack([losses[k].detach().float() for k in losses] + [total.detach().float(),
                                                                            grad_norm.detach().float()]).tolist()
        named = dict(zip(list(losses) + ["total", "grad_norm"], values))
        if not math.isfinite(named["grad_norm"]) and not self.use_amp:
            # (with AMP an inf gradient is the scaler's business: it skips the step and lowers the scale)
            optimizer.zero_grad(set_to_none=True)
            return {**base, "status": "nonfinite", "reason": "gradient norm was not finite"}
        scaler.step(optimizer)
        scaler.update()
        optimizer.zero_grad(set_to_none=True)
        return {**base, "status": "ok", "losses": named}


def _fmt_losses(values: dict) -> str:
    return ", ".join(f"{k} {v:.4g}" for k, v in values.items())


def _format_row(row: dict, total: int) -> str:
    parts = [f"iter {row['iter']}/{total}", f"lr {row['lr']:.2e}"]
    parts += [f"{k} {row[k]:.4f}" for k in (*LOSS_NAMES, "total") if k in row]
    parts.append(f"{row['images_per_s']:.2f} img/s")
    return "  ".join(parts)


def _json_safe(obj):
    """Metadata for the model file: NaN/inf become null (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def train(cfg: Config, **kwargs) -> TrainResult:
    """Trainer(cfg, **kwargs).train()"""
    return Trainer(cfg, **kwargs).train()


def _with_defaults(saved: dict) -> dict:
    """A checkpoint's config with the keys added to the package since it was written filled in by their defaults,
    so that resuming an older run notes only what really changed (a new key left at its default changes nothing).
    A config the package cannot read any more (a key since removed) is compared as it was saved."""
    try:
        return to_dict(from_dict(Config, saved))
    except (ValueError, TypeError):
        return saved


__all__ = ["Trainer", "TrainResult", "train", "CHECKPOINT_FORMAT", "peak_memory_mb"]
