"""The Python API: ``PlaneSegNet.from_pretrained(...)`` and ``.predict(rgb) -> Planes``."""
from __future__ import annotations

import time
import warnings
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from .config import ModelConfig, load_config
from .errors import InputError, ModelFileError
from .model.checkpoint import load_state_strict, read_model_file, save_model_file
from .model.network import NetworkOutput, PlaneSegModel, build_model
from .ops.letterbox import Letterbox, letterbox_resize, to_input_tensor
from .ops.postprocess import Detections, assemble, detect
from .structures import Planes

# Flush float denormals to zero, here at import, before torch starts its worker threads: x86 threads inherit this
# mode only when they are created, and the tiny activations of a trained network made the convolutions of the
# bundled model 5-10x slower in threads without it (docs/BENCHMARKS.md, "Any laptop"). forward() sets it again
# for the calling thread.
torch.set_flush_denormal(True)

ASSETS = Path(__file__).resolve().parent / "assets"
BUNDLED_MODEL = ASSETS / "models" / "planesegnet_lite.safetensors"


class PlaneSegNet:
    """A network plus its pre- and post-processing.

        model = PlaneSegNet.from_pretrained()              # the bundled lite model
        model = PlaneSegNet.from_pretrained("model.safetensors")
        model = PlaneSegNet.from_pretrained("planesegnet_r101")   # a config: randomly initialised heads
        planes = model.predict(rgb)                        # (H, W, 3) uint8 RGB -> Planes at (H, W)
    """

    _fused = None      # inference copy of `network` (model/fuse.py), rebuilt when its weights change
    _fused_key = None
    #: the layout of ``preprocess``'s output: channels_last for torch's convolutions (OnnxPlaneSegNet: dense NCHW)
    input_channels_last = True

    def __init__(self, network: PlaneSegModel, cfg: ModelConfig, *, device="cpu", trained: bool = True,
                 source: str = "", metadata: Optional[dict] = None):
        self.cfg = cfg
        self.device = torch.device(device)
        self.network = network.to(self.device).eval()
        if self.device.type == "cpu":
            self.network = self.network.to(memory_format=torch.channels_last)
        self.trained = trained
        self.source = source
        self.metadata = metadata or {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_pretrained(cls, path_or_config=None, *, device="cpu", runtime: str = "torch",
                        overrides: Sequence[str] = ()) -> "PlaneSegNet":
        """A model file (.safetensors with embedded config), a config (name or YAML path; weights random except a
        pretrained backbone), or None for the bundled model. ``overrides``: ``model.post.nms=fast`` etc."""
        if runtime not in ("torch", "onnx"):
            raise ValueError(f"unknown runtime {runtime!r} (torch or onnx)")
        if path_or_config is None:
            if BUNDLED_MODEL.is_file():
                path_or_config = BUNDLED_MODEL
            else:
                warnings.warn("no bundled trained model in this installation: using a RANDOMLY INITIALISED lite "
                              "model (ImageNet backbone); its planes are meaningless", stacklevel=2)
                path_or_config = "planesegnet_lite"
        p = Path(path_or_config)
        if p.suffix.lower() == ".onnx":
            from .engine.onnx_runtime import OnnxPlaneSegNet

            return OnnxPlaneSegNet.from_file(p, overrides=overrides)
        is_model_file = p.suffix in (".safetensors", ".pt", ".pth", ".bin", ".ckpt") or (
            p.is_file() and p.suffix not in (".yaml", ".yml"))
        if is_model_file:
            cfg, state, meta = read_model_file(p)
            cfg = _apply_overrides(cfg, overrides)
            # the weights come from the file: no need to load ImageNet weights first
            network = build_model(dc_replace(cfg, backbone=dc_replace(cfg.backbone, pretrained=None)))
            load_state_strict(network, state, p)
            model = cls(network, cfg, device=device, trained=bool(meta.get("trained", True)), source=str(p),
                        metadata=meta)
        else:
            cfg = _apply_overrides(load_config(path_or_config).model, overrides)
            model = cls(build_model(cfg), cfg, device=device, trained=False, source=str(path_or_config))
        if runtime == "onnx":
            from .engine.onnx_runtime import OnnxPlaneSegNet  # issue: ONNX backend

            return OnnxPlaneSegNet.from_torch(model)
        return model

    def save(self, path, *, metadata: Optional[dict] = None) -> Path:
        meta = {"trained": self.trained, **self.metadata, **(metadata or {})}
        return save_model_file(path, self.network.state_dict(), self.cfg, metadata=meta)

    # ------------------------------------------------------------------ stages (also timed by `planeseg bench`)
    @property
    def input_size(self) -> tuple[int, int]:
        """(H, W) of the network input."""
        return self.cfg.input.height, self.cfg.input.width

    def preprocess(self, images: Sequence[np.ndarray]) -> tuple[torch.Tensor, list[Letterbox]]:
        """list of (H, W, 3) uint8 RGB -> (B, 3, Hin, Win) normalised (in ``input_channels_last`` layout),
        letterboxes. Each image is resized, then normalised straight into the zeroed input (no padded copy)."""
        h, w = self.input_size
        resized, lbs = [], []
        for rgb in images:
            _check_rgb(rgb)
            r, lb = letterbox_resize(rgb, h, w)
            resized.append(r)
            lbs.append(lb)
        x = to_input_tensor(resized, lbs, self.cfg.input.mean, self.cfg.input.std, size=(h, w),
                            channels_last=self.input_channels_last)
        return x.to(self.device), lbs

    @property
    def inference_network(self) -> PlaneSegModel:
        """What ``forward`` runs: a copy of ``network`` with BatchNorms folded and the head's prediction convs merged
        (model/fuse.py; same outputs up to float rounding, ~40 % less backbone time in eager torch). ``network``
        stays the canonical module (its state dict is what ``save`` writes); an in-place change of its weights
        (tensor version counters) or a train() switch makes the next call rebuild the copy."""
        from .model.fuse import fuse_for_inference

        net = self.network
        if not isinstance(net, torch.nn.Module) or net.training:
            return net  # an onnxruntime graph, or a network being trained
        # listing the tensors costs ~1 ms, reading their version counters ~0.1 ms: list them once per copy
        if self._fused is not None and self._fused_key[0] is net and \
                [t._version for t in self._fused_key[1]] == self._fused_key[2]:
            return self._fused
        tensors = [*net.parameters(), *net.buffers()]
        fused = fuse_for_inference(net)
        if self.device.type == "cpu":
            fused = fused.to(memory_format=torch.channels_last)
        self._fused, self._fused_key = fused, (net, tensors, [t._version for t in tensors])
        return self._fused

    @torch.inference_mode()
    def forward(self, x: torch.Tensor) -> NetworkOutput:
        # denormal floats (e.g. a dark image through small random weights) are up to 20x slower on x86
        torch.set_flush_denormal(True)
        return self.inference_network(x)

    def detect(self, out: NetworkOutput, index: int = 0, *, nms: Optional[str] = None) -> Detections:
        p = self.cfg.post
        h, w = self.input_size
        anchors = self.network.anchors(h, w, device=out.box_deltas.device)
        return detect(out.box_deltas[index], out.class_logits[index], out.coefficients[index], anchors,
                      nms=nms or p.nms, conf_threshold=p.conf_threshold, top_k=p.top_k,
                      max_detections=p.max_detections, iou_threshold=p.iou_threshold, iou_low=p.iou_low,
                      iou_high=p.iou_high, similarity=p.similarity, input_size=(h, w))

    def assemble(self, det: Detections, prototypes: torch.Tensor, lb: Letterbox, *,
                 score_threshold: Optional[float] = None) -> Planes:
        st = self.cfg.post.score_threshold if score_threshold is None else score_threshold
        return assemble(det, prototypes, lb, proto_stride=self.network.proto_stride,
                        mask_threshold=self.cfg.post.mask_threshold, score_threshold=st,
                        rescore=self.cfg.post.rescore, mask_scorer=self._mask_scorer())

    def _mask_scorer(self):
        """The mask-IoU head's scoring function, or None (a model without one; an ONNX file carries none)."""
        if self.cfg.post.rescore != "maskiou":
            return None
        head = (getattr(self.network, "maskiou", None) if isinstance(self.network, torch.nn.Module)
                else getattr(self, "maskiou_head", None))  # an ONNX model carries it beside its graph
        if head is None:
            raise ValueError(f"{self.source or self.cfg.name}: post.rescore=maskiou needs a mask-IoU head "
                             "(model.maskiou_head=true, trained); use post.rescore=mask_mean or none")

        def score(logits, boxes):
            with torch.inference_mode():  # predict runs outside autograd: no graph through the head
                return head.score(logits, boxes)
        return score

    # ------------------------------------------------------------------ prediction
    def predict(self, rgb: np.ndarray, *, score_threshold: Optional[float] = None, nms: Optional[str] = None,
                depth: Optional[np.ndarray] = None, intrinsics: Optional[dict] = None) -> Planes:
        """(H, W, 3) uint8 RGB (grayscale (H, W) and RGBA are converted) -> Planes at (H, W), sorted by score.

        score_threshold: drop detections at or below it (default: the config's; 0.0 for evaluation).
        depth (H, W) metres + intrinsics {fx, fy, cx, cy}: also fit each plane's [nx, ny, nz, d].
        """
        return self.predict_batch([rgb], score_threshold=score_threshold, nms=nms,
                                  depths=None if depth is None else [depth], intrinsics=intrinsics)[0]

    def predict_batch(self, images: Sequence[np.ndarray], *, score_threshold: Optional[float] = None,
                      nms: Optional[str] = None, depths=None, intrinsics: Optional[dict] = None) -> list[Planes]:
        images = [_as_rgb(im) for im in images]
        x, lbs = self.preprocess(images)
        out = self.forward(x)
        results = []
        for i, lb in enumerate(lbs):
            planes = self.assemble(self.detect(out, i, nms=nms), out.prototypes[i], lb,
                                   score_threshold=score_threshold)
            if depths is not None and depths[i] is not None:
                planes = attach_planes(planes, depths[i], intrinsics)
            results.append(planes)
        return results

    def timed_predict(self, rgb: np.ndarray, **kw) -> tuple[Planes, float]:
        t = time.perf_counter()
        planes = self.predict(rgb, **kw)
        return planes, time.perf_counter() - t

    def __repr__(self) -> str:
        state = "trained" if self.trained else "UNTRAINED (random heads)"
        return f"PlaneSegNet({self.cfg.name}, {state}, input {self.cfg.input.width}x{self.cfg.input.height})"


def attach_planes(planes: Planes, depth: np.ndarray, intrinsics: Optional[dict]) -> Planes:
    """Fit each mask's 3D plane robustly from depth (the labeller's fitter)."""
    if intrinsics is None:
        raise InputError("plane fitting from depth needs camera intrinsics (fx, fy, cx, cy)")
    from .labelling import fit_mask_planes

    h, w = planes.image_size
    if depth.shape[:2] != (h, w):
        raise InputError(f"depth is {depth.shape[1]}x{depth.shape[0]} but the image is {w}x{h}")
    params = fit_mask_planes(planes.masks.numpy(), depth, intrinsics)
    return dc_replace(planes, planes=torch.as_tensor(np.asarray(params, dtype=np.float32)).reshape(-1, 4))


def _as_rgb(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    elif a.ndim == 3 and a.shape[2] == 1:
        a = np.repeat(a, 3, axis=2)
    if a.dtype == np.uint16:
        a = (a.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and a.size and np.nanmax(a) <= 1.0:
            a = np.clip(np.nan_to_num(a) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        else:
            a = np.clip(a, 0, 255).astype(np.uint8)
    return a


def _check_rgb(a: np.ndarray) -> None:
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise InputError(f"expected an (H, W, 3) uint8 RGB image, got shape {a.shape} dtype {a.dtype}")
    if a.shape[0] < 2 or a.shape[1] < 2:
        raise InputError(f"image of {a.shape[1]}x{a.shape[0]} pixels is too small")


def _apply_overrides(cfg: ModelConfig, overrides: Sequence[str]) -> ModelConfig:
    if not overrides:
        return cfg
    from .config import Config, from_dict, parse_overrides, to_dict, _deep_update

    tree = {"model": to_dict(cfg)}
    tree = _deep_update(tree, parse_overrides(overrides))
    unknown = set(tree) - {"model"}
    if unknown:
        raise ValueError(f"only model.* overrides apply to a model file, got {sorted(unknown)[0]}")
    return from_dict(Config, tree).model
