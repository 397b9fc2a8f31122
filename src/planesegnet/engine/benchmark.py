"""`planeseg bench`: per-stage latency, GFLOP, this machine's fp32 matmul rate and the fraction of the arithmetic
limit reached. Everything is measured in the same run, on the same threads."""
from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Callable

import numpy as np
import torch

from ..utils.cpu import cpu_info, isa_caps, kernel_isa


def _timeit(fn: Callable, *, repeats: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1000.0)
    return times


def _summary(times: list[float]) -> dict:
    q = np.percentile(times, [10, 50, 90])
    return {"median": float(q[1]), "p10": float(q[0]), "p90": float(q[2]), "min": float(min(times)),
            "stdev": float(statistics.pstdev(times)) if len(times) > 1 else 0.0, "runs": len(times)}


def matmul_gflops(*, n: int = 2048, repeats: int = 10) -> float:
    """This machine's sustained fp32 matmul rate (GFLOP/s) at the current thread count: median of n³ matmuls."""
    a = torch.randn(n, n)
    b = torch.randn(n, n)
    times = _timeit(lambda: torch.mm(a, b), repeats=repeats, warmup=2)
    return 2 * n ** 3 / (statistics.median(times) / 1000.0) / 1e9


def conv_gflops(*, channels: int = 256, size: int = 96, repeats: int = 10) -> float:
    """Sustained fp32 rate of a large 3×3 convolution (channels_last, oneDNN): on some CPUs (MKL's sgemm on AMD)
    convolutions run well above torch.mm, so this is the better estimate of what a CNN can reach."""
    conv = torch.nn.Conv2d(channels, channels, 3, padding=1, bias=False).to(memory_format=torch.channels_last)
    x = torch.randn(1, channels, size, size).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        times = _timeit(lambda: conv(x), repeats=repeats, warmup=2)
    return 2 * channels * channels * 9 * size * size / (statistics.median(times) / 1000.0) / 1e9


def count_gflop(network: torch.nn.Module, x: torch.Tensor) -> float:
    """GFLOP of one forward, 2 × multiply-accumulates, as torch.utils.flop_counter counts them."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        network(x)
    return counter.get_total_flops() / 1e9


def synthetic_boxes(n: int, height: int, width: int, *, seed: int = 0) -> torch.Tensor:
    """n plane-like boxes (sides 5–60 % of the image) for the post-processing timing."""
    g = torch.Generator().manual_seed(seed)
    wh = (torch.rand(n, 2, generator=g) * 0.55 + 0.05) * torch.tensor([width, height])
    xy = torch.rand(n, 2, generator=g) * (torch.tensor([width, height]) - wh)
    return torch.cat([xy, xy + wh], 1)


def run_benchmark(model, *, width: int, height: int, repeats: int = 10, warmup: int = 2,
                  detections: int = 100, image: np.ndarray | None = None) -> dict:
    """Time the stages of ``model`` on one width × height image (letterboxed to the model's input size)."""
    from ..ops.letterbox import Letterbox
    from ..ops.nms import fast_feature_nms, fast_nms
    from ..ops.postprocess import Detections

    net = getattr(model, "inference_network", model.network)  # torch: the fused copy that predict runs
    post = model.cfg.post
    if image is None:
        rng = np.random.default_rng(0)
        image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    x, lbs = model.preprocess([image])
    ms: dict[str, dict] = {}

    # the onnx runtime's network is one graph: backbone / fpn / heads_protonet cannot be timed apart there and
    # are left out of "ms"; "network" is the whole graph in both runtimes
    runtime = getattr(model, "runtime", "torch")
    split_stages = all(hasattr(net, part) for part in ("trunk", "fpn", "head", "protonet"))

    with torch.inference_mode():
        ms["preprocess"] = _summary(_timeit(lambda: model.preprocess([image]), repeats=repeats, warmup=warmup))
        if split_stages:
            c2, feats = net.trunk(x)  # c2: ProtoNet's skip input, or None
            ms["backbone"] = _summary(_timeit(lambda: net.trunk(x), repeats=repeats, warmup=warmup))
            pyramid = net.fpn(*feats)
            ms["fpn"] = _summary(_timeit(lambda: net.fpn(*feats), repeats=repeats, warmup=warmup))
            ms["heads_protonet"] = _summary(_timeit(lambda: (net.head(pyramid), net.protonet(pyramid[0], c2)),
                                                    repeats=repeats, warmup=warmup))
        out = net(x)
        ms["network"] = _summary(_timeit(lambda: net(x), repeats=repeats, warmup=warmup))
        ms["suppression"] = _summary(_timeit(lambda: model.detect(out, 0), repeats=repeats * 3, warmup=warmup))
        det = model.detect(out, 0)
        ms["assembly"] = _summary(_timeit(lambda: model.assemble(det, out.prototypes[0], lbs[0]),
                                          repeats=repeats * 3, warmup=warmup))
        ms["total"] = _summary(_timeit(lambda: model.predict(image), repeats=repeats, warmup=warmup))

        # post-processing at a fixed load: `detections` masks at the image size, from the real prototypes
        n_cand = max(post.top_k, detections)
        boxes_c = synthetic_boxes(n_cand, height, width)
        scores_c = torch.rand(n_cand, generator=torch.Generator().manual_seed(1))
        coef_c = out.coefficients[0, :n_cand].float()
        t_fast = _timeit(lambda: fast_nms(boxes_c, scores_c, iou_threshold=post.iou_threshold, top_k=200),
                         repeats=200, warmup=10)
        t_ff = _timeit(lambda: fast_feature_nms(boxes_c, scores_c, coef_c, iou_low=post.iou_low,
                                                iou_high=post.iou_high, similarity=post.similarity, top_k=200),
                       repeats=200, warmup=10)
        ms["fast_nms_n200"] = _summary(t_fast)
        ms["ff_nms_n200"] = _summary(t_ff)
        lb = Letterbox.fit(height, width, *model.input_size)
        fixed = Detections(boxes=lb.boxes_to_input(boxes_c[:detections]), scores=scores_c[:detections] + 1.0,
                           coefficients=coef_c[:detections])

        def post_fixed():
            keep = fast_feature_nms(boxes_c, scores_c, coef_c, iou_low=post.iou_low, iou_high=post.iou_high,
                                    similarity=post.similarity, top_k=200)
            planes = model.assemble(fixed, out.prototypes[0], lb, score_threshold=0.0)
            return keep, planes

        ms[f"post_{detections}det"] = _summary(_timeit(post_fixed, repeats=repeats * 2, warmup=warmup))

    # an exported graph carries the torch network's count (the same arithmetic)
    gflop = float(net.gflop) if runtime != "torch" and hasattr(net, "gflop") else count_gflop(net, x)
    cpu = cpu_info()
    rate = matmul_gflops()
    conv_rate = conv_gflops()
    limit_ms = gflop / rate * 1000.0
    total = ms["total"]["median"]
    return {
        "model": model.cfg.name,
        "runtime": runtime,
        "trained": bool(getattr(model, "trained", True)),
        "size": f"{model.cfg.input.width}x{model.cfg.input.height}",
        "image": f"{width}x{height}",
        "fps": 1000.0 / total,
        "ms": {k: round(v["median"], 3) for k, v in ms.items()},
        "spread": {k: {kk: round(vv, 3) for kk, vv in v.items()} for k, v in ms.items()},
        "gflop": round(gflop, 3),
        "matmul_gflops": round(rate, 2),
        "limit_ms": round(limit_ms, 3),
        "limit_fraction": round(limit_ms / total, 4),
        "network_limit_fraction": round(limit_ms / ms["network"]["median"], 4),
        "conv_gflops": round(conv_rate, 2),
        "conv_limit_fraction": round(gflop / conv_rate * 1000.0 / total, 4),
        "achieved_gflops": round(gflop / total * 1000.0, 2),
        "ff_minus_fast_nms_ms": round(ms["ff_nms_n200"]["median"] - ms["fast_nms_n200"]["median"], 4),
        "detections_in_total": len(det),
        "threads": int(getattr(net, "threads", 0) or torch.get_num_threads()),
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, {platform.processor() or platform.system()}",
        # which CPU, and the vector ISA its kernels ran with (lowered by ONEDNN_MAX_CPU_ISA etc., in isa_caps):
        # timings compare only between runs with the same cpu and isa
        "cpu": cpu.model,
        "isa": kernel_isa(cpu, runtime=runtime),
        "isa_cpu": cpu.isa,
        "vnni": cpu.vnni,
        "isa_caps": isa_caps(),
        "torch": torch.__version__,
    }
