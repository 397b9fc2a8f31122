"""The onnxruntime backend: ``PlaneSegNet.from_pretrained(..., runtime="onnx")`` and ``OnnxPlaneSegNet.from_file``.

OnnxPlaneSegNet is a PlaneSegNet whose ``network`` is an ``OnnxGraph``: the exported network (fixed input size,
outputs box_deltas, class_logits, coefficients, prototypes) run by an onnxruntime InferenceSession, returning the
same ``NetworkOutput`` of torch tensors as the torch network. Pre-processing gives the torch runtime's input
values bit for bit, written straight into the NCHW array the session reads (``input_channels_last``);
post-processing (suppression, mask assembly, upsampling) is the torch runtime's own code, so both runtimes give
the same planes up to float rounding. See planesegnet.engine.export for why post-processing stays outside the graph.

    model = PlaneSegNet.from_pretrained("model.safetensors", runtime="onnx")   # exports in memory (seconds)
    model = OnnxPlaneSegNet.from_file("model.onnx")                          # a `planeseg export` file
    planes = model.predict(rgb)

Threads: onnxruntime's intra-op pool gets ``threads`` (default: torch's thread count, i.e. the cores) and does
not spin between runs (``session.intra_op.allow_spinning = 0``): spinning workers would steal the cores from the
numpy/OpenCV post-processing that follows each run.
"""
from __future__ import annotations

import os
from dataclasses import replace as dc_replace
from pathlib import Path
from typing import Optional, Sequence, Union

import numpy as np
import torch

from ..api import PlaneSegNet
from ..config import ModelConfig
from ..errors import ModelFileError, PlaneSegError
from ..model.network import NetworkOutput, PlaneSegModel, build_model
from .export import OUTPUT_NAMES, export_config, export_proto, read_maskiou_head, read_onnx_metadata


def session_options(threads: Optional[int] = None):
    """onnxruntime SessionOptions for low-latency batch-1 inference on ``threads`` cores."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(threads or torch.get_num_threads() or os.cpu_count() or 1)
    so.inter_op_num_threads = 1  # one graph at a time: parallelism is inside the operators
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    # denormal floats (tiny activations, e.g. of flat or black frames) are 10-100x slower on x86; they change no
    # result that matters
    so.add_session_config_entry("session.set_denormal_as_zero", "1")
    so.log_severity_level = 3  # errors only: no per-session warnings on the user's terminal
    return so


class OnnxGraph:
    """The exported network in an onnxruntime session; stands where PlaneSegModel stands in a PlaneSegNet.

    __call__(images (B, 3, H, W) float, H × W = the export size) -> NetworkOutput of CPU torch tensors
    (semantic_logits None). The graph has batch 1; a batch runs image by image.
    ``geometry`` is a PlaneSegModel of the same config (weights unused: it may live on the meta device) that
    supplies the anchors and the prototype stride with exactly the torch runtime's arithmetic.
    """

    training = False

    def __init__(self, model: Union[bytes, str, Path], cfg: ModelConfig, *, geometry: PlaneSegModel,
                 gflop: float = float("nan"), threads: Optional[int] = None, path: Optional[Path] = None):
        import onnxruntime as ort

        self.cfg = cfg
        self.geometry = geometry
        self.proto_stride = geometry.proto_stride
        self.gflop = gflop
        self.path = path
        self.threads = int(threads or torch.get_num_threads() or 1)
        source = model if isinstance(model, bytes) else str(model)
        try:
            self.session = ort.InferenceSession(source, session_options(self.threads),
                                                providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own Fail / InvalidGraph / ... types
            where = path or "the exported graph"
            raise ModelFileError(f"{where}: onnxruntime cannot load it ({type(e).__name__}: "
                                 f"{str(e).splitlines()[0] if str(e) else ''})") from None
        inputs = self.session.get_inputs()
        names = [o.name for o in self.session.get_outputs()]
        if len(inputs) != 1 or tuple(names) != OUTPUT_NAMES:
            raise ModelFileError(f"{path or 'graph'}: expected one input and outputs {OUTPUT_NAMES}, got "
                                 f"{[i.name for i in inputs]} -> {names}")
        self.input_name = inputs[0].name
        shape = inputs[0].shape
        expected = [1, 3, cfg.input.height, cfg.input.width]
        if list(shape) != expected:
            raise ModelFileError(f"{path or 'graph'}: input shape {shape} does not match the embedded config "
                                 f"({expected})")
        anchors = self.session.get_outputs()[0].shape[1]
        if anchors != self.anchors(cfg.input.height, cfg.input.width).shape[0]:
            raise ModelFileError(f"{path or 'graph'}: {anchors} anchors in the graph, but the config gives "
                                 f"{self.anchors(cfg.input.height, cfg.input.width).shape[0]}")

    def anchors(self, height: int, width: int, device=None) -> torch.Tensor:
        """(A, 4) cx, cy, w, h in input pixels (PlaneSegModel.anchors)."""
        return self.geometry.anchors(height, width, device=device)

    def run_numpy(self, images: np.ndarray) -> list[np.ndarray]:
        """images (1, 3, H, W) float32 C-contiguous -> [box_deltas, class_logits, coefficients, prototypes]."""
        return self.session.run(None, {self.input_name: images})

    def __call__(self, images: torch.Tensor) -> NetworkOutput:
        h, w = self.cfg.input.height, self.cfg.input.width
        if images.dim() != 4 or tuple(images.shape[1:]) != (3, h, w):
            raise PlaneSegError(f"the ONNX graph takes (B, 3, {h}, {w}) inputs, got {tuple(images.shape)}")
        # channels_last -> NCHW contiguous: onnxruntime reads the buffer as dense NCHW
        x = images.detach().float().cpu().contiguous().numpy()
        per_image = [self.run_numpy(x[i:i + 1]) for i in range(x.shape[0])]
        outs = [torch.from_numpy(np.concatenate(parts, 0)) if len(parts) > 1 else torch.from_numpy(parts[0])
                for parts in zip(*per_image)]
        return NetworkOutput(*outs)

    # nn.Module-like no-ops so code written for the torch network works unchanged
    def eval(self) -> "OnnxGraph":
        return self

    def to(self, *args, **kwargs) -> "OnnxGraph":
        return self


def maskiou_graph(head) -> bytes:
    """The mask-IoU head (model/maskiou.py: 3×3 convs with ReLU, global max pool, linear on the pooled features
    and the two box features, sigmoid) as a small ONNX graph: masks (n, 1, S, S), box_features (n, 2) -> iou
    (n, 1). Built from the head's weights with onnx.helper (no tracing: milliseconds). onnxruntime runs it in
    ~0.2 ms for a frame's detections where torch's dispatch of the same tiny convolutions takes ~0.6 ms."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    layers = list(head.convs)
    if len(layers) % 2 or not all(isinstance(c, torch.nn.Conv2d) and isinstance(r, torch.nn.ReLU)
                                  for c, r in zip(layers[0::2], layers[1::2])):
        raise PlaneSegError(f"mask-IoU head: expected Conv2d/ReLU pairs, got {[type(m).__name__ for m in layers]}")
    inits, nodes, x = [], [], "masks"
    for i, conv in enumerate(layers[0::2]):
        inits += [numpy_helper.from_array(conv.weight.detach().float().cpu().numpy(), f"w{i}"),
                  numpy_helper.from_array(conv.bias.detach().float().cpu().numpy(), f"b{i}")]
        nodes += [helper.make_node("Conv", [x, f"w{i}", f"b{i}"], [f"conv{i}"], kernel_shape=list(conv.kernel_size),
                                   strides=list(conv.stride), pads=[*conv.padding, *conv.padding]),
                  helper.make_node("Relu", [f"conv{i}"], [f"relu{i}"])]
        x = f"relu{i}"
    inits += [numpy_helper.from_array(head.fc.weight.detach().float().cpu().numpy(), "fc_w"),
              numpy_helper.from_array(head.fc.bias.detach().float().cpu().numpy(), "fc_b")]
    nodes += [helper.make_node("ReduceMax", [x], ["pooled"], axes=[2, 3], keepdims=0),
              helper.make_node("Concat", ["pooled", "box_features"], ["features"], axis=1),
              helper.make_node("Gemm", ["features", "fc_w", "fc_b"], ["linear"], transB=1),
              helper.make_node("Sigmoid", ["linear"], ["iou"])]
    s = head.size
    graph = helper.make_graph(nodes, "maskiou", [
        helper.make_tensor_value_info("masks", TensorProto.FLOAT, ["n", 1, s, s]),
        helper.make_tensor_value_info("box_features", TensorProto.FLOAT, ["n", 2])],
        [helper.make_tensor_value_info("iou", TensorProto.FLOAT, ["n", 1])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])  # ReduceMax axes: attribute
    onnx.checker.check_model(model)
    return model.SerializeToString()


class OnnxMaskScorer:
    """``MaskIoUHead.score`` with the head's convolutions in onnxruntime (one thread: it is ~0.2 ms of work) and
    the resampling in torch, as in the head itself; same scores up to float rounding (~1e-7)."""

    def __init__(self, head):
        import onnxruntime as ort

        self.head = head
        self.session = ort.InferenceSession(maskiou_graph(head), session_options(1),
                                            providers=["CPUExecutionProvider"])

    def __call__(self, logits: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
        if logits.shape[0] == 0:
            return logits.new_zeros((0,), dtype=torch.float32)
        masks, features = self.head.inputs(logits, boxes)
        iou = self.session.run(None, {"masks": masks.contiguous().numpy(),
                                      "box_features": features.contiguous().numpy()})[0]
        return torch.from_numpy(iou[:, 0])


def _geometry(cfg: ModelConfig) -> PlaneSegModel:
    """A weightless network of ``cfg`` (meta device) for anchors, prototype stride and FLOP counting."""
    cfg = dc_replace(cfg, backbone=dc_replace(cfg.backbone, pretrained=None))
    with torch.device("meta"):
        return build_model(cfg).eval()


class OnnxPlaneSegNet(PlaneSegNet):
    """PlaneSegNet with the network run by onnxruntime; same predict / predict_batch / timed_predict / preprocess /
    forward / detect / assemble, same outputs. ``runtime`` = "onnx"; ``torch_network`` is the torch network it was
    exported from (None when loaded from a .onnx file); ``onnx_path`` the file (None when exported in memory)."""

    runtime = "onnx"
    input_channels_last = False  # preprocess writes the dense NCHW array onnxruntime reads: no layout copy
    _scorer: Optional["OnnxMaskScorer"] = None

    def __init__(self, graph: OnnxGraph, cfg: ModelConfig, *, trained: bool = True, source: str = "",
                 metadata: Optional[dict] = None, torch_network: Optional[PlaneSegModel] = None):
        # not PlaneSegNet.__init__: there is no torch network to move or convert
        self.cfg = cfg
        self.device = torch.device("cpu")
        self.network = graph
        self.torch_network = torch_network
        self.maskiou_head = getattr(torch_network, "maskiou", None)  # the mask-IoU head runs in torch
        self.trained = trained
        self.source = source
        self.metadata = metadata or {}

    def _mask_scorer(self):
        """PlaneSegNet._mask_scorer with the mask-IoU head in onnxruntime (``OnnxMaskScorer``, built once per
        head); ``maskiou_head`` stays the torch module."""
        if self.cfg.post.rescore != "maskiou" or self.maskiou_head is None:
            return super()._mask_scorer()  # None, or the error that names the missing head
        if self._scorer is None or self._scorer.head is not self.maskiou_head:
            self._scorer = OnnxMaskScorer(self.maskiou_head)
        return self._scorer

    @property
    def onnx_path(self) -> Optional[Path]:
        return self.network.path

    @classmethod
    def from_torch(cls, model: PlaneSegNet, *, size: Optional[tuple[int, int]] = None,
                   threads: Optional[int] = None) -> "OnnxPlaneSegNet":
        """Export ``model``'s network in memory (a few seconds for the lite model) and open it in onnxruntime.
        size = (width, height), default the model's input size."""
        cfg = export_config(model.cfg, size)
        meta = {"trained": bool(model.trained), "source": str(model.source)}
        proto, gflop = export_proto(model.inference_network, cfg, metadata=meta)
        graph = OnnxGraph(proto.SerializeToString(), cfg, geometry=model.network, gflop=gflop, threads=threads)
        return cls(graph, cfg, trained=model.trained, source=model.source, metadata=dict(model.metadata),
                   torch_network=model.network)

    @classmethod
    def from_file(cls, path, *, overrides: Sequence[str] = (), threads: Optional[int] = None) -> "OnnxPlaneSegNet":
        """A .onnx file written by ``planeseg export`` (fp32 or int8). ``overrides`` may change model.post.* only:
        everything else is fixed in the graph."""
        from ..api import _apply_overrides

        path = Path(path)
        cfg, gflop, meta = read_onnx_metadata(path)
        try:
            new_cfg = _apply_overrides(cfg, overrides)
        except ValueError as e:
            raise PlaneSegError(f"{path}: {e}") from None
        if dc_replace(new_cfg, post=cfg.post) != cfg:
            raise PlaneSegError(f"{path}: only model.post.* overrides apply to an ONNX file (the network and its "
                                f"input size are fixed in the graph); got {list(overrides)}")
        geometry = _geometry(new_cfg)
        graph = OnnxGraph(path, new_cfg, geometry=geometry, gflop=gflop, threads=threads, path=path)
        model = cls(graph, new_cfg, trained=bool(meta.get("trained", True)), source=str(path), metadata=meta)
        model.maskiou_head = read_maskiou_head(path)
        return model

    def save(self, path, *, metadata: Optional[dict] = None) -> Path:
        if self.torch_network is None:
            raise ModelFileError(f"{self.source}: an ONNX model has no torch weights to save as a model file")
        meta = {"trained": self.trained, **self.metadata, **(metadata or {})}
        from ..model.checkpoint import save_model_file

        return save_model_file(path, self.torch_network.state_dict(), self.cfg, metadata=meta)

    def __repr__(self) -> str:
        state = "trained" if self.trained else "UNTRAINED (random heads)"
        return (f"OnnxPlaneSegNet({self.cfg.name}, {state}, input {self.cfg.input.width}x{self.cfg.input.height}, "
                f"{self.network.threads} threads)")
