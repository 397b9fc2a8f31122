"""ONNX export of a PlaneSegNet network, and optional int8 quantisation with onnxruntime's tools.

The graph is the differentiable network only, through a thin wrapper with a fixed input size and a flat tuple of
outputs (no tracing branches inside the model):

    images (1, 3, H, W) float32, normalised as PlaneSegNet.preprocess makes it
    -> box_deltas (1, A, 4), class_logits (1, A, C+1), coefficients (1, A, k), prototypes (1, Hp, Wp, k)

Post-processing (score filter, top-k, FF-NMS, mask assembly, upsampling) stays outside the graph, in the same
torch/OpenCV code the torch runtime uses (planesegnet.ops.postprocess), because that is the faster place for it:
everything after the network is data-dependent (a variable number of candidates, FF-NMS has no ONNX operator and
ONNX's NonMaxSuppression is greedy), and the exact mask pasting only interpolates each kept mask inside its box
(one cv2.warpAffine per mask), which an ONNX graph can only express as a full-image Resize of every candidate.
Measured on the lite model at 320x240: the whole post-processing is ~1 ms of a ~10-20 ms frame, so moving it into
the graph could not gain more than that even if it were free. Anchors are constants computed in Python
(``network.anchors(H, W)``).

The file is self-describing: ``metadata_props`` carry the model config (with the export input size), so
``OnnxPlaneSegNet.from_file(path)`` rebuilds the pre- and post-processing from the .onnx file alone.
"""
from __future__ import annotations

import contextlib
import io
import base64
import json
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch
from torch import nn

from ..config import ModelConfig, from_dict, replace, to_dict
from ..errors import ModelFileError, PlaneSegError
from ..utils.io import atomic_path

FORMAT = "planesegnet-onnx/1"
MASKIOU_PROP = "planesegnet.maskiou"  # base64 safetensors of the mask-IoU head, when the model has one
INPUT_NAME = "images"
OUTPUT_NAMES = ("box_deltas", "class_logits", "coefficients", "prototypes")
DEFAULT_OPSET = 18  # GridSample (deformable convs) needs >= 16; 18 is the dynamo exporter's native opset


class ExportWrapper(nn.Module):
    """The network as ONNX sees it: images (1, 3, H, W) -> (box_deltas, class_logits, coefficients, prototypes).

    Only a flat tuple of tensors crosses the graph boundary (no NamedTuple, no None for the training-only
    semantic head)."""

    def __init__(self, network: nn.Module):
        super().__init__()
        self.network = network

    def forward(self, images: torch.Tensor):
        out = self.network(images)
        return out.box_deltas, out.class_logits, out.coefficients, out.prototypes


@dataclass(frozen=True)
class ExportInfo:
    """What ``export_onnx`` wrote. size = (width, height) of the fixed input; gflop per frame (torch's count)."""
    path: Optional[Path]
    size: tuple[int, int]
    gflop: float
    opset: int
    num_anchors: int
    bytes: int


def export_config(cfg: ModelConfig, size: Optional[tuple[int, int]]) -> ModelConfig:
    """The model config with the export input size (width, height); the network itself is size-agnostic."""
    if size is None:
        return cfg
    width, height = (int(v) for v in size)
    if width < 32 or height < 32:
        raise PlaneSegError(f"export size {width}x{height}: both sides must be at least 32 pixels")
    return replace(cfg, **{"input.width": width, "input.height": height})


@contextlib.contextmanager
def _quiet_exporter():
    """The dynamo exporter logs progress lines and 'torchvision is not installed' warnings for every export."""
    names = ["torch.onnx", "torch.onnx._internal.exporter._registration", "torch.export", "onnxscript"]
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def export_proto(network: nn.Module, cfg: ModelConfig, *, opset: int = DEFAULT_OPSET,
                 metadata: Optional[dict] = None):
    """Trace ``network`` at cfg's input size -> (onnx.ModelProto with weights inside and metadata_props, gflop).

    The network is exported in eval mode and restored to its previous mode; its weights are not changed."""
    import onnx

    from .benchmark import count_gflop

    height, width = cfg.input.height, cfg.input.width
    device = next(network.parameters()).device  # a model on a GPU exports from there
    example = torch.zeros(1, 3, height, width, device=device)
    was_training = network.training
    network.eval()
    try:
        gflop = count_gflop(network, example)
        wrapper = ExportWrapper(network).eval()
        # the exporter traces with autograd off but needs real (non-inference) tensors
        with torch.inference_mode(False), torch.no_grad(), _quiet_exporter():
            try:
                program = torch.onnx.export(wrapper, (example,), None, dynamo=True, opset_version=opset,
                                            input_names=[INPUT_NAME], output_names=list(OUTPUT_NAMES),
                                            external_data=False, optimize=True, verbose=False)
            except Exception as e:  # the exporter raises many types; the user needs the model and the reason
                raise PlaneSegError(f"ONNX export of {cfg.name} at {width}x{height} failed: "
                                    f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from e
    finally:
        network.train(was_training)
    proto = program.model_proto
    props = {"planesegnet.format": FORMAT, "planesegnet.config": json.dumps(to_dict(cfg)),
             "planesegnet.gflop": f"{gflop:.6f}",
             "planesegnet.metadata": json.dumps({"torch": torch.__version__, **(metadata or {})})}
    head = getattr(network, "maskiou", None)
    if head is not None:
        # the mask-IoU head runs after suppression, outside the graph: its few weights travel as safetensors bytes
        from safetensors.torch import save as save_tensors

        state = {k: v.detach().cpu().contiguous() for k, v in head.state_dict().items()}
        props[MASKIOU_PROP] = base64.b64encode(save_tensors(state)).decode("ascii")
    onnx.helper.set_model_props(proto, props)
    proto.producer_name = "planesegnet"
    return proto, gflop


def save_proto(proto, path) -> int:
    """Write an ONNX model as ONE file (weights inside, no .onnx.data), atomically. Returns its size in bytes."""
    data = proto.SerializeToString()
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return len(data)


def export_onnx(model, path, *, size: Optional[tuple[int, int]] = None, opset: int = DEFAULT_OPSET,
                metadata: Optional[dict] = None) -> ExportInfo:
    """Export a PlaneSegNet (torch runtime) to ``path`` for a fixed input ``size`` = (width, height), default the
    model's input size. The model config (with that size), ``trained`` and ``source`` go into metadata_props."""
    cfg = export_config(model.cfg, size)
    meta = {"trained": bool(getattr(model, "trained", True)), "source": str(getattr(model, "source", "")),
            **(getattr(model, "metadata", None) or {}), **(metadata or {})}
    # the fused copy (BatchNorms folded, one prediction conv): a smaller graph with the same arithmetic
    proto, gflop = export_proto(getattr(model, "inference_network", model.network), cfg, opset=opset,
                                metadata=_jsonable(meta))
    n = save_proto(proto, path)
    return ExportInfo(path=Path(path), size=(cfg.input.width, cfg.input.height), gflop=gflop, opset=opset,
                      num_anchors=int(model.network.anchors(cfg.input.height, cfg.input.width).shape[0]), bytes=n)


def _jsonable(meta: dict) -> dict:
    out = {}
    for k, v in meta.items():
        try:
            json.dumps(v)
            out[k] = v
        except (TypeError, ValueError):
            out[k] = str(v)
    return out


def read_maskiou_head(path):
    """The mask-IoU head stored in a PlaneSegNet .onnx file's metadata (``export_proto``), or None."""
    import onnx
    from safetensors.torch import load as load_tensors

    from ..model.maskiou import MaskIoUHead

    proto = onnx.load(str(path), load_external_data=False)
    props = {p.key: p.value for p in proto.metadata_props}
    if MASKIOU_PROP not in props:
        return None
    try:
        state = load_tensors(base64.b64decode(props[MASKIOU_PROP]))
        head = MaskIoUHead()
        head.load_state_dict(state)
    except Exception as e:  # corrupt bytes or other shapes: name the file
        raise ModelFileError(f"{path}: the embedded mask-IoU head does not load ({type(e).__name__}: {e})") from None
    return head.eval()


def read_onnx_metadata(model_or_path) -> tuple[ModelConfig, float, dict]:
    """(ModelConfig, gflop, metadata) from a PlaneSegNet .onnx file's metadata_props (or an onnx.ModelProto)."""
    import onnx

    if isinstance(model_or_path, (str, Path)):
        path = Path(model_or_path)
        if not path.is_file():
            raise ModelFileError(f"{path}: no such ONNX file")
        try:
            # only the graph structure is needed here, not the weights
            proto = onnx.load(str(path), load_external_data=False)
        except Exception as e:  # onnx raises DecodeError / ValueError / ... for a file that is not ONNX
            raise ModelFileError(f"{path}: not an ONNX file ({type(e).__name__})") from None
        where = str(path)
    else:
        proto, where = model_or_path, "ONNX model"
    props = {p.key: p.value for p in proto.metadata_props}
    if props.get("planesegnet.format") != FORMAT or "planesegnet.config" not in props:
        raise ModelFileError(f"{where}: an ONNX file, but not one exported by `planeseg export` (no embedded config)")
    try:
        cfg = from_dict(ModelConfig, json.loads(props["planesegnet.config"]), "model")
        meta = json.loads(props.get("planesegnet.metadata", "{}"))
        gflop = float(props.get("planesegnet.gflop", "nan"))
    except (ValueError, TypeError) as e:
        raise ModelFileError(f"{where}: embedded config is invalid ({e})") from None
    return cfg, gflop, meta


# ---------------------------------------------------------------------------------------------- int8


def quantize_int8(fp32_path, out_path, calibration: Sequence[np.ndarray], *, per_channel: bool = True,
                  reduce_range: bool = True) -> Path:
    """Static int8 quantisation (QDQ, per-channel weights, uint8 activations) with onnxruntime's tools.

    calibration: normalised network inputs, each (1, 3, H, W) float32 (``PlaneSegNet.preprocess`` output), from
    images like those the model will see; a few dozen suffice. The metadata_props are kept, with
    ``planesegnet.quantization`` added. Measured on the lite network (docs/BENCHMARKS.md): ~2.4x faster than fp32
    on a CPU with VNNI (Xeon, AVX-512 VNNI), 1.4-1.6x on an AVX2-only one (Zen 3).

    reduce_range (default): weights in [-64, 64] (7 bits) instead of [-127, 127], so that the int8 file computes
    the same on every x86 CPU. Without VNNI (AVX2, AVX-512 before Cascade Lake) onnxruntime's u8·s8 kernels sum
    pairs of products into int16 with saturation (vpmaddubsw): 2·255·127 = 64,770 overflows 32,767, and how often
    depends on the data, so a file calibrated on a VNNI machine silently loses accuracy on an AVX2 laptop;
    2·255·64 = 32,640 cannot overflow. VNNI (vpdpbusd) accumulates exactly either way.
    """
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    if not calibration:
        raise PlaneSegError("int8 quantisation needs at least one calibration image")

    class _Reader(CalibrationDataReader):
        def __init__(self):
            self._items = iter(calibration)

        def get_next(self):
            x = next(self._items, None)
            return None if x is None else {INPUT_NAME: np.ascontiguousarray(x, dtype=np.float32)}

    fp32_path, out_path = Path(fp32_path), Path(out_path)
    source = onnx.load(str(fp32_path))
    props = {p.key: p.value for p in source.metadata_props}
    with atomic_path(out_path) as tmp, warnings.catch_warnings(), _quiet_exporter():
        warnings.simplefilter("ignore")
        pre = tmp.with_name(tmp.name + ".pre.onnx")
        try:
            # shape inference + constant folding first, as onnxruntime recommends before quantize_static
            quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
            quantize_static(str(pre), str(tmp), _Reader(), quant_format=QuantFormat.QDQ, per_channel=per_channel,
                            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                            reduce_range=reduce_range)
        finally:
            if pre.exists():
                pre.unlink()
        quantized = onnx.load(str(tmp))
        props["planesegnet.quantization"] = json.dumps({"method": "static QDQ", "weights": "int8 per-channel"
                                                        if per_channel else "int8", "activations": "uint8",
                                                        "weight_range": "7 bit" if reduce_range else "8 bit",
                                                        "calibration_images": len(calibration)})
        del quantized.metadata_props[:]
        onnx.helper.set_model_props(quantized, props)
        onnx.save_model(quantized, str(tmp), save_as_external_data=False)
    return out_path
