"""ONNX export (lite and r50 at tiny sizes): one self-describing file, and onnxruntime's planes equal torch's on a
second input unlike the one the export traced (boxes within 0.5 px, mask IoU >= 0.99, same number of planes).
Then the onnxruntime backend behind the PlaneSegNet API (same interface, `bench` keys), on the same lite export
(exports cost seconds each, so every test here shares the two), and int8 quantisation of the bundled trained model,
judged by its detections."""
import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper
from PIL import Image

import planesegnet

from planesegnet import Planes, PlaneSegNet
from planesegnet.engine.export import (FORMAT, OUTPUT_NAMES, export_config, export_onnx, quantize_int8,
                                       read_onnx_metadata)
from planesegnet.engine.onnx_runtime import OnnxGraph, OnnxPlaneSegNet, session_options
from planesegnet.errors import ModelFileError, PlaneSegError
from planesegnet.ops.boxes import box_iou
from planesegnet.ops.masks import assemble_mask_logits
from plane_pairs import pair_planes

# numerically sensitive: torch vs onnxruntime, fp32 vs int8; `make test` reruns
# these tests with the kernels capped to AVX2 (Makefile)
pytestmark = pytest.mark.numeric

CONFIGS = {
    # rescore=none: see tests/commands/test_cli_export.py (TINY); re-scoring is compared in test_maskiou.py
    "lite": ("planesegnet_lite", ["model.backbone.pretrained=null", "model.input.width=160",
                                  "model.input.height=120", "model.post.rescore=none"], (160, 120)),
    # ProtoNet with the C2 skip: a fourth backbone output read by the graph
    "lite_skip": ("planesegnet_lite", ["model.backbone.pretrained=null", "model.input.width=160",
                                       "model.input.height=120", "model.post.rescore=none",
                                       "model.protonet.skip_c2=true"], (160, 120)),
    "r50": ("planesegnet_r50", ["model.backbone.pretrained=null", "model.input.width=128",
                                "model.input.height=96"], (128, 96)),
}


def scene(height: int, width: int, seed: int) -> np.ndarray:
    """A flat-coloured room-like picture: rectangles of uniform colour plus mild noise."""
    rng = np.random.default_rng(seed)
    img = np.empty((height, width, 3), np.uint8)
    img[:] = rng.integers(0, 255, 3)
    for _ in range(6):
        x0, y0 = rng.integers(0, width - 10), rng.integers(0, height - 10)
        x1, y1 = x0 + rng.integers(5, width // 2), y0 + rng.integers(5, height // 2)
        img[y0:y1, x0:x1] = rng.integers(0, 255, 3)
    return (img + rng.integers(0, 20, img.shape)).clip(0, 255).astype(np.uint8)


def make_lively(model: PlaneSegNet, rgb: np.ndarray) -> PlaneSegNet:
    """Rescale the random prediction layers so that outputs vary like a trained model's: box deltas ~0.3, plane
    logits ~N(-3, 1.5) (a few hundred candidates), coefficients and prototypes O(1), and mask logits of the kept
    detections centred on 0 (masks neither all empty nor all full). Without this, a freshly initialised head gives
    near-constant outputs and the comparison below would prove little."""
    net = model.network
    x, _ = model.preprocess([rgb])
    targets = {net.head.box: 0.3, net.head.cls: 1.5, net.head.coef: 1.5, net.protonet.project: 1.0}
    with torch.no_grad():
        if net.protonet.skip is not None:  # it starts at zero, which would leave its path untested
            torch.nn.init.normal_(net.protonet.skip.weight, std=0.5)
        seen = {conv: [] for conv in targets}
        hooks = []
        for conv in targets:  # leaf layers: rescaling one does not change what the others see
            conv.bias.zero_()
            hooks.append(conv.register_forward_hook(lambda m, i, o: seen[m].append(o.detach())))
        net(x)  # the unfused network: model.forward runs a fused copy, in which these convs are not run
        for hook in hooks:
            hook.remove()
        for conv, target in targets.items():
            conv.weight.mul_(target / torch.cat([o.flatten() for o in seen[conv]]).std())
        net.head.cls.bias.view(-1, 2)[:, 0] = 3.0  # background logit: most anchors are background
        out = model.forward(x)
        # a common coefficient bias b (bisection) so that the kept masks' mean logit is ~0; coefficients are
        # tanh(z + b), and z is recovered from this unbiased run
        z = torch.atanh(out.coefficients.clamp(-1 + 1e-6, 1 - 1e-6))
        lo, hi = -3.0, 3.0
        for _ in range(12):
            b = (lo + hi) / 2
            det = model.detect(out._replace(coefficients=torch.tanh(z + b)), 0)
            mean = assemble_mask_logits(out.prototypes[0].float(), det.coefficients).mean()
            lo, hi = (b, hi) if mean < 0 else (lo, b)
        net.head.coef.bias.fill_((lo + hi) / 2)
    return model


_EXPORTS: dict = {}


def export_once(key, tmp_path_factory):
    """(key, torch model, .onnx path, ExportInfo), exported on first use."""
    if key not in _EXPORTS:
        name, overrides, size = CONFIGS[key]
        torch.manual_seed(0)
        model = make_lively(PlaneSegNet.from_pretrained(name, overrides=overrides), scene(size[1], size[0], 0))
        path = tmp_path_factory.mktemp("onnx") / f"{key}.onnx"
        _EXPORTS[key] = (key, model, path, export_onnx(model, path))
    return _EXPORTS[key]


@pytest.fixture(scope="module", params=sorted(CONFIGS))
def exported(request, tmp_path_factory):
    return export_once(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def lite(tmp_path_factory):
    """(torch model, the same network through onnxruntime)"""
    _, model, path, _ = export_once("lite", tmp_path_factory)
    return model, OnnxPlaneSegNet.from_file(path)


def match_planes(ref, got, model):
    """Pairs (ref index, got index, box distance) of two float32 runs, asserting that every plane clearly above the
    cut has a partner (plane_pairs.py: near-tied scores may swap, the plane at the cut may differ). 0.5 px and 1e-4
    in score are ~100x the float32 differences of two runtimes (oneDNN vs MLAS, AVX2 vs AVX-512: ~1e-6)."""
    pairs, missing_ref, missing_got = pair_planes(ref, got, threshold=model.cfg.post.score_threshold,
                                                  cap=model.cfg.post.max_detections, score_tol=1e-4, box_px=0.5)
    assert len(pairs) > 0 and not missing_ref and not missing_got, (len(pairs), missing_ref, missing_got)
    return pairs


def test_export_is_one_self_describing_file(exported):
    key, model, path, info = exported
    assert path.is_file() and not path.with_name(path.name + ".data").exists()
    assert not list(path.parent.glob(".*"))  # the atomic write left nothing behind
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto)
    assert [o.name for o in proto.graph.output] == list(OUTPUT_NAMES)
    dims = [d.dim_value for d in proto.graph.input[0].type.tensor_type.shape.dim]
    assert dims == [1, 3, model.cfg.input.height, model.cfg.input.width]  # fixed input size
    props = {p.key: p.value for p in proto.metadata_props}
    assert props["planesegnet.format"] == FORMAT
    cfg, gflop, meta = read_onnx_metadata(path)
    assert cfg == model.cfg and meta["trained"] is False
    assert gflop == pytest.approx(info.gflop) and gflop > 0
    assert info.num_anchors == model.network.anchors(*model.input_size).shape[0]
    assert json.loads(props["planesegnet.config"])["backbone"]["name"] == model.cfg.backbone.name


def test_onnxruntime_matches_torch_on_a_second_input(exported):
    key, model, path, _ = exported
    onnx_model = OnnxPlaneSegNet.from_file(path)
    w, h = model.cfg.input.width, model.cfg.input.height
    # the export traced a zero image; these are different pictures, one of them at a different size and aspect
    for rgb in (scene(h, w, 3), scene(int(h * 1.6), int(w * 1.5), 4)):
        ref = model.predict(rgb)
        got = onnx_model.predict(rgb)
        assert int(ref.masks.sum()) > 0  # some masks are not empty: the IoU check below has something to test
        for i, j, dist in match_planes(ref, got, model):
            assert abs(float(ref.scores[i]) - float(got.scores[j])) < 1e-4
            # mask logits differ by ~1e-5: only pixels whose logit is that close to 0 can flip, a sliver of the
            # boundary, far under 1 % of a mask
            inter = int((ref.masks[i] & got.masks[j]).sum())
            union = int((ref.masks[i] | got.masks[j]).sum())
            assert union == 0 or inter / union >= 0.99, (key, i, inter, union)
    # the raw outputs agree too, and they really depend on the input
    x, _ = model.preprocess([scene(h, w, 5)])
    a, b = model.forward(x), onnx_model.forward(x)
    # float32 through ~30 layers in two runtimes' kernels (oneDNN vs MLAS, each AVX2 or AVX-512) differs by
    # ~1e-6-1e-5 of an output's scale; 1e-4 of it (at least 1e-4) leaves 10x room, and a wrong op is off by O(1)
    for name, ta, tb in zip(OUTPUT_NAMES, a, b):
        assert ta.shape == tb.shape and tb.dtype == torch.float32
        assert torch.allclose(ta, tb, atol=1e-4 * max(1.0, float(ta.abs().max()))), name
    x0, _ = model.preprocess([scene(h, w, 6)])
    assert not torch.allclose(onnx_model.forward(x0).class_logits, b.class_logits)


def test_from_file_errors_name_the_file(tmp_path, exported):
    _, model, path, _ = exported
    with pytest.raises(PlaneSegError, match="at least 32"):
        export_config(model.cfg, (16, 16))
    assert export_config(model.cfg, (96, 64)).input.height == 64
    text = tmp_path / "notes.onnx"
    text.write_text("not a protobuf")
    with pytest.raises(ModelFileError, match="notes.onnx"):
        OnnxPlaneSegNet.from_file(text)
    with pytest.raises(ModelFileError, match="missing.onnx"):
        OnnxPlaneSegNet.from_file(tmp_path / "missing.onnx")
    # an ONNX file that `planeseg export` did not write has no config to rebuild the post-processing from
    node = onnx.helper.make_node("Relu", ["images"], ["y"])
    graph = onnx.helper.make_graph([node], "g", [onnx.helper.make_tensor_value_info("images", 1, [1, 3, 8, 8])],
                                   [onnx.helper.make_tensor_value_info("y", 1, [1, 3, 8, 8])])
    foreign = tmp_path / "foreign.onnx"
    onnx.save(onnx.helper.make_model(graph), str(foreign))
    with pytest.raises(ModelFileError, match="foreign.onnx.*no embedded config"):
        OnnxPlaneSegNet.from_file(foreign)
    # post-processing overrides apply; anything fixed in the graph does not
    m = OnnxPlaneSegNet.from_file(path, overrides=["model.post.nms=fast", "model.post.score_threshold=0.6"])
    assert m.cfg.post.nms == "fast" and m.cfg.post.score_threshold == 0.6
    with pytest.raises(PlaneSegError, match="only model.post"):
        OnnxPlaneSegNet.from_file(path, overrides=["model.input.width=320"])
    with pytest.raises(ModelFileError, match="no torch weights"):
        m.save(tmp_path / "x.safetensors")


def test_same_interface_and_planes_as_torch(lite):
    torch_model, onnx_model = lite
    assert isinstance(onnx_model, OnnxPlaneSegNet) and isinstance(onnx_model, PlaneSegNet)
    assert onnx_model.runtime == "onnx" and isinstance(onnx_model.network, OnnxGraph)
    assert onnx_model.cfg == torch_model.cfg and onnx_model.input_size == (120, 160)
    assert onnx_model.trained == torch_model.trained and onnx_model.source.endswith("lite.onnx")
    rgb = scene(75, 130, 8)
    x, lbs = onnx_model.preprocess([rgb])
    out = onnx_model.forward(x)
    ref = torch_model.forward(x)
    for a, b in zip(out[:4], ref[:4]):
        assert isinstance(a, torch.Tensor) and a.shape == b.shape
    det = onnx_model.detect(out, 0)
    planes = onnx_model.assemble(det, out.prototypes[0], lbs[0])
    assert isinstance(planes, Planes) and planes.masks.shape[1:] == (75, 130)
    expected = torch_model.predict(rgb)
    match_planes(expected, planes, torch_model)
    # a batch runs image by image through the batch-1 graph and gives the single-image results
    batch = onnx_model.predict_batch([rgb, scene(60, 80, 9)])
    assert torch.equal(batch[0].masks, onnx_model.predict(rgb).masks)
    assert batch[1].masks.shape[1:] == (60, 80)
    planes, seconds = onnx_model.timed_predict(rgb, score_threshold=0.0, nms="fast")
    assert len(planes) >= len(expected) and 0 < seconds < 10
    with pytest.raises(PlaneSegError, match="takes"):
        onnx_model.forward(torch.zeros(1, 3, 64, 64))
    assert "OnnxPlaneSegNet" in repr(onnx_model)


def test_onnx_preprocess_is_the_torch_input_bit_for_bit(lite):
    """OnnxPlaneSegNet.preprocess writes the dense NCHW array onnxruntime reads: same values as the torch
    runtime's channels_last input (a table look-up of the same float32 arithmetic: exact, no tolerance)."""
    torch_model, onnx_model = lite
    images = [scene(75, 130, 8), scene(120, 160, 3), scene(200, 90, 5)]  # padded below, exact fit, padded right
    x_torch, lbs_torch = torch_model.preprocess(images)
    x_onnx, lbs_onnx = onnx_model.preprocess(images)
    assert lbs_onnx == lbs_torch and x_onnx.is_contiguous() and x_onnx.dtype == torch.float32
    assert torch.equal(x_onnx, x_torch)


def test_mask_iou_head_in_onnxruntime_scores_as_in_torch():
    """OnnxMaskScorer (the head's convs in onnxruntime) against MaskIoUHead.score on the same logits. Scores are
    sigmoids in [0, 1] of three small convolutions (<= 9·32 = 288 products per sum) and a 66-input linear layer:
    float32 summation-order differences between oneDNN and MLAS kernels (any ISA) are ~1e-6 at most; 1e-5 bounds
    them, while any wrong weight, stride or padding changes scores by ~1e-2."""
    from planesegnet.engine.onnx_runtime import OnnxMaskScorer
    from planesegnet.model.maskiou import MaskIoUHead

    torch.manual_seed(0)
    head = MaskIoUHead().eval()
    with torch.no_grad():
        for p in head.parameters():
            p.mul_(3.0)  # livelier than the initialisation: scores spread over (0, 1)
    logits = torch.randn(9, 30, 40) * 4
    boxes = torch.tensor([[0, 0, 40, 30], [3, 4, 20, 25], [10.5, 2.25, 39, 9], [0, 0, 1, 1], [5, 5, 6, 29],
                          [20, 10, 40, 30], [1, 1, 38, 3], [7, 7, 9, 9], [0, 15, 40, 16]], dtype=torch.float32)
    scorer = OnnxMaskScorer(head)
    with torch.inference_mode():
        expected = head.score(logits, boxes)
    got = scorer(logits, boxes)
    assert got.shape == (9,) and float(expected.max() - expected.min()) > 0.1
    assert torch.allclose(got, expected, rtol=0, atol=1e-5), (got - expected).abs().max()
    assert scorer(logits[:0], boxes[:0]).shape == (0,)


def test_session_does_not_spin_and_uses_the_cores():
    so = session_options(3)
    assert so.intra_op_num_threads == 3 and so.inter_op_num_threads == 1
    assert so.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    assert session_options().intra_op_num_threads == torch.get_num_threads()


def test_bench_reports_the_same_keys_for_onnx(lite, monkeypatch):
    from planesegnet.engine import benchmark

    # the machine's matmul / conv peaks are not what this test is about: measure them small
    matmul, conv = benchmark.matmul_gflops, benchmark.conv_gflops
    monkeypatch.setattr(benchmark, "matmul_gflops", lambda: matmul(n=256, repeats=2))
    monkeypatch.setattr(benchmark, "conv_gflops", lambda: conv(channels=32, size=32, repeats=2))
    torch_model, onnx_model = lite
    result = benchmark.run_benchmark(onnx_model, width=160, height=120, repeats=2, warmup=1, detections=10,
                                     image=scene(120, 160, 10))
    for key in ("fps", "ms", "gflop", "matmul_gflops", "limit_fraction", "cpu", "isa"):
        assert key in result
    assert result["isa"] == result["isa_cpu"]  # onnxruntime's kernels ignore the ISA caps: the CPU's own ISA runs
    assert result["runtime"] == "onnx" and result["threads"] == torch.get_num_threads()
    assert {"preprocess", "network", "suppression", "assembly", "total"} <= set(result["ms"])
    # one graph: its backbone / fpn / heads cannot be timed apart
    assert not {"backbone", "fpn", "heads_protonet"} & set(result["ms"])
    x, _ = torch_model.preprocess([scene(120, 160, 10)])
    assert result["gflop"] == pytest.approx(benchmark.count_gflop(torch_model.network, x), abs=1e-3)
    assert result["fps"] == pytest.approx(1000.0 / result["ms"]["total"], rel=0.01)


SAMPLES = Path(planesegnet.__file__).parent / "assets" / "samples"


@pytest.fixture(scope="module")
def bundled_int8(tmp_path_factory):
    """(fp32 path, int8 path, fp32 model, int8 model) of the bundled trained model, both through onnxruntime,
    int8 calibrated on three bundled synthetic samples. A trained model, not a random one: only its detections
    mean something to compare (a random head gives a hundred near-tied planes whose set and order any rounding
    reshuffles)."""
    tmp = tmp_path_factory.mktemp("int8")
    fp32 = tmp / "bundled.onnx"
    export_onnx(PlaneSegNet.from_pretrained(), fp32)
    # scores = class probabilities (rescore=none): int8 changes the graph, and the error budget below is derived
    # for a softmax score; the mask-IoU re-scoring runs in fp32 torch after the graph in both models
    plain = ["model.post.rescore=none"]
    f_model = OnnxPlaneSegNet.from_file(fp32, overrides=plain)
    # calibration on synthetic and real frames, as the bundled model is trained on both (tested on others)
    calibration = [f_model.preprocess([sample(n)])[0].contiguous().numpy()
                   for n in ("synth_1", "synth_2", "synth_3", "tum_fr1_rpy_1")]
    int8 = quantize_int8(fp32, tmp / "int8.onnx", calibration)
    return fp32, int8, f_model, OnnxPlaneSegNet.from_file(int8, overrides=plain)


def sample(name: str) -> np.ndarray:
    path = next(p for p in (SAMPLES / f"{name}.png", SAMPLES / f"{name}.jpg") if p.is_file())
    return np.asarray(Image.open(path).convert("RGB"))


def int8_disagreements(ref: Planes, got: Planes, *, threshold: float, cell_px: float) -> list[str]:
    """How the int8 planes ``got`` differ from the fp32 planes ``ref`` (same graph, same image) by more than int8
    rounding explains; [] if they agree.

    One error budget for every head output: int8 rounds each activation to 1/255 of its calibrated range, and over
    the ~20 quantised layers of the lite network these roundings add up to a few tenths of a unit on the outputs;
    eps = 0.4 (a logit, or a box delta) bounds that with room. Everything below follows from eps:
    - the same plane is the one of mask IoU >= 0.5, the criterion AP50 counts a detection by;
    - a score is a softmax of two logits, slope <= 1/4, so scores move <= eps/4 = 0.1: a plane scoring within 0.1
      of the threshold may exist on one side only, any other must be paired;
    - a mask is the bilinear interpolation of prototype-resolution logits, thresholded at 0: an eps-small logit
      error moves its boundary by less than half a prototype cell wherever the boundary is sharp (the logit
      changes by more than eps across half a cell there), so the mean boundary displacement, sum |A xor B| / sum
      boundary length of A over the paired planes, must stay under cell_px / 2 (a cell measured in image pixels).
      Over the frame's planes together, not plane by plane: a hesitant mask (|P Cᵀ| < eps over much of its
      plane) moves wholesale, and trained models have one now and then (the bundled v9 had a 4.4–6.9 px plane on
      synth_1 and synth_2, v12 a 10.8 px one on synth_4, the other planes of those frames under 4 px);
    - boxes decode deltas in units of 0.1 (centre) and 0.2 (log size) of the anchor, about the box's own size, so
      eps moves each edge by <= 0.2 eps = 8 % of the side: box IoU >= (1 - 2 * 0.08)^2 ~ 0.7.
    A broken quantisation (wrong scales, wrong calibration, saturating kernels) moves outputs by whole units and
    fails this; the test below checks one such model does."""
    margin, min_box_iou = 0.1, 0.7
    inter = ref.masks.flatten(1).float() @ got.masks.flatten(1).float().T
    area_ref, area_got = ref.masks.flatten(1).sum(1).float(), got.masks.flatten(1).sum(1).float()
    iou = inter / (area_ref[:, None] + area_got[None, :] - inter).clamp(min=1)
    pairs, paired_ref, paired_got = [], set(), set()
    for k in iou.flatten().argsort(descending=True).tolist():  # greedy, best overlap first, as COCO matching
        i, j = divmod(k, iou.shape[1])
        if iou[i, j] < 0.5:
            break
        if i not in paired_ref and j not in paired_got:
            pairs.append((i, j))
            paired_ref.add(i)
            paired_got.add(j)
    problems = [f"fp32 plane {i} (score {float(ref.scores[i]):.2f}) has no int8 partner" for i in range(len(ref))
                if i not in paired_ref and ref.scores[i] >= threshold + margin]
    problems += [f"int8 plane {j} (score {float(got.scores[j]):.2f}) has no fp32 partner" for j in range(len(got))
                 if j not in paired_got and got.scores[j] >= threshold + margin]
    moved, boundaries, shifts = 0, 0, []
    for i, j in pairs:
        a, b = ref.masks[i].numpy().astype(np.uint8), got.masks[j].numpy().astype(np.uint8)
        boundary = int((a - cv2.erode(a, np.ones((3, 3), np.uint8))).sum())
        xor = int((a ^ b).sum())
        moved, boundaries = moved + xor, boundaries + boundary
        shifts.append((xor / max(boundary, 1), i))
        box = float(box_iou(ref.boxes[i:i + 1], got.boxes[j:j + 1])[0, 0])
        if box < min_box_iou:
            problems.append(f"plane {i}: box IoU {box:.2f} < {min_box_iou}")
    shift = moved / max(boundaries, 1)
    if shift > cell_px / 2:
        worst, i = max(shifts)
        problems.append(f"mask boundaries moved {shift:.1f} px on average (> {cell_px / 2:.1f}; plane {i}: "
                        f"{worst:.1f} px)")
    return problems


def int8_anchor_disagreements(f_model, q_model, rgb: np.ndarray, *, threshold: float) -> tuple[int, list[str]]:
    """The int8 network against fp32 before suppression: at every anchor whose fp32 score is >= threshold + 0.2,
    the int8 score and box of the same anchor. -> (number of such anchors, problems).

    Why not the planes, as int8_disagreements compares them: on real frames the bundled model has near-tied
    anchors on one plane (box IoU near the NMS threshold, scores 0.9 vs 0.65) whose masks differ, and which one
    survives suppression flips under any tiny change of the input: fp32 against fp32 on the same frame with +-1
    grey level of noise shows the same "plane lost" on tum_fr1_rpy_2 and cape_tunnel as int8 does
    (docs/BENCHMARKS.md). What int8 must keep is the network's outputs; the same budget eps = 0.4 applies:
    - a score is softmax(l1 - l0) and both logits move by <= eps, their difference by <= 2 eps; the slope of
      the softmax in it is <= 1/4, so |score change| <= eps / 2 = 0.2;
    - boxes: each edge moves by <= 8 % of the side (see int8_disagreements): box IoU >= 0.7.
    Masks are not compared per anchor: a hesitant mask (|P Cᵀ| < 1 over much of its plane) moves wholesale with
    the 0.1-logit median error of int8, so a per-anchor mask bound would not follow from eps."""
    x, _ = f_model.preprocess([rgb])
    ref, got = f_model.forward(x), q_model.forward(x)
    score_ref = torch.softmax(ref.class_logits[0].float(), -1)[:, 1:].max(1).values
    score_got = torch.softmax(got.class_logits[0].float(), -1)[:, 1:].max(1).values
    idx = torch.nonzero(score_ref >= threshold + 0.2).squeeze(1)
    from planesegnet.ops.boxes import decode_boxes

    anchors = f_model.network.anchors(*f_model.input_size)[idx]
    box_ref = decode_boxes(ref.box_deltas[0][idx].float(), anchors)
    box_got = decode_boxes(got.box_deltas[0][idx].float(), anchors)
    problems = []
    for k, a in enumerate(idx.tolist()):
        ds = abs(float(score_ref[a] - score_got[a]))
        if ds > 0.2:
            problems.append(f"anchor {a}: score {float(score_ref[a]):.2f} -> {float(score_got[a]):.2f}")
        iou = float(box_iou(box_ref[k:k + 1], box_got[k:k + 1])[0, 0])
        if iou < 0.7:
            problems.append(f"anchor {a}: box IoU {iou:.2f} < 0.7")
    return len(idx), problems


def test_int8_quantisation_is_smaller_and_keeps_the_planes(bundled_int8, tmp_path):
    fp32, int8, f_model, q_model = bundled_int8
    assert int8.stat().st_size < fp32.stat().st_size / 2.5  # int8 weights
    assert not list(int8.parent.glob(".*"))  # no temporary files left
    cfg, _, _ = read_onnx_metadata(int8)  # the config survives quantisation
    assert dataclasses.replace(cfg, post=f_model.cfg.post) == f_model.cfg  # only the rescore override differs
    proto = onnx.load(str(int8))
    props = {p.key: p.value for p in proto.metadata_props}
    assert "static QDQ" in props["planesegnet.quantization"]
    # Same arithmetic on every x86 CPU: without VNNI (AVX2 laptops) onnxruntime's u8 x s8 kernels add pairs of
    # products in int16 with saturation; weights within [-64, 64] keep 2 * 255 * 64 = 32640 under 32767, so no
    # pair can saturate and an AVX2 CPU computes the integers a VNNI CPU does (quantize_int8's reduce_range).
    weights = [numpy_helper.to_array(t) for t in proto.graph.initializer if t.data_type == onnx.TensorProto.INT8]
    assert weights and max(int(np.abs(w.astype(np.int32)).max()) for w in weights) <= 64

    threshold = f_model.cfg.post.score_threshold
    # a synthetic frame that is not a calibration image: the planes themselves. On the real frames the planes after
    # suppression are not a fair test (int8_anchor_disagreements: fp32 loses the same planes under +-1 grey level of
    # noise), so those are compared before suppression below
    for name in ("synth_4",):
        rgb = sample(name)
        ref, got = f_model.predict(rgb), q_model.predict(rgb)
        assert len(ref) >= 3  # something to compare: the trained model finds several planes here
        cell_px = f_model.network.proto_stride / f_model.preprocess([rgb])[1][0].scale_x
        problems = int8_disagreements(ref, got, threshold=threshold, cell_px=cell_px)
        assert not problems, (name, problems)

    # the real frames (not calibration images): the network's outputs at the confident anchors
    for name in ("tum_fr1_rpy_2", "cape_tunnel"):
        n, problems = int8_anchor_disagreements(f_model, q_model, sample(name), threshold=threshold)
        assert n >= 5 and not problems, (name, n, problems)

    # the comparison can fail: the same file with one layer's weight scales 1.5x off (the first depthwise conv,
    # whose error every later layer sees) is caught
    init = {t.name: t for t in proto.graph.initializer}
    node = next(n for n in proto.graph.node if n.op_type == "DequantizeLinear" and n.input[0] in init
                and init[n.input[0]].data_type == onnx.TensorProto.INT8)
    scale = init[node.input[1]]
    scale.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(scale) * np.float32(1.5), scale.name))
    broken = tmp_path / "broken.onnx"
    onnx.save(proto, str(broken))
    b_model = OnnxPlaneSegNet.from_file(broken, overrides=["model.post.rescore=none"])
    found = []
    for name in ("cape_tunnel", "synth_4"):
        rgb = sample(name)
        cell_px = f_model.network.proto_stride / f_model.preprocess([rgb])[1][0].scale_x
        found += int8_disagreements(f_model.predict(rgb), b_model.predict(rgb), threshold=threshold, cell_px=cell_px)
    assert found
    # and the pre-suppression comparison can fail: the prediction conv's weight scales 1.5x off
    proto = onnx.load(str(int8))
    init = {t.name: t for t in proto.graph.initializer}
    node = next(n for n in proto.graph.node if n.op_type == "DequantizeLinear" and "head.merged" in n.input[0]
                and n.input[0] in init and init[n.input[0]].data_type == onnx.TensorProto.INT8)
    scale = init[node.input[1]]
    scale.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(scale) * np.float32(1.5), scale.name))
    onnx.save(proto, str(broken))
    b_model = OnnxPlaneSegNet.from_file(broken, overrides=["model.post.rescore=none"])
    assert int8_anchor_disagreements(f_model, b_model, sample("tum_fr1_rpy_2"), threshold=threshold)[1]
    with pytest.raises(PlaneSegError, match="calibration"):
        quantize_int8(fp32, tmp_path / "none.onnx", [])
