HELP = "Time a model: per-stage milliseconds, FPS, GFLOP and the fraction of this machine's arithmetic limit."
EXAMPLES = """\
  planeseg bench                                         # bundled model at its input size
  planeseg bench --model planesegnet_r101 --size 640x480 model.backbone.dcn_stages=[]
  planeseg bench --model planesegnet_lite --size 320x240 --image 640x480 --json
  planeseg bench --model my_model.safetensors --threads 2 --repeats 20
  ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2 ATEN_CPU_CAPABILITY=avx2 planeseg bench --image 640x480
      # torch's kernels as an AVX2 laptop runs them, on an AVX-512 machine (onnxruntime has no such cap)
The model runs at --size (the config's input size is overridden); 'limit_fraction' = (GFLOP / measured matmul
GFLOP/s) / end-to-end time, i.e. 1.0 means the run is as fast as the arithmetic allows. 'cpu' and 'isa' (the
vector ISA the kernels ran with: AVX-512, AVX2 or other, after any cap in 'isa_caps') say which machine a number
belongs to: compare timings only between runs with the same two."""


def add_arguments(p):
    p.add_argument("--model", default=None, help="model file or config name (default: bundled model)")
    p.add_argument("--size", default=None, help="WxH input size (default: the model's)")
    p.add_argument("--image", default=None, help="WxH of the test image (default: --size); e.g. 640x480 for a "
                   "320x240 model: letterboxing and upsampling to the image are then part of the timing")
    p.add_argument("--runtime", choices=["torch", "onnx"], default="torch")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    p.add_argument("--detections", type=int, default=100, help="detections for the fixed post-processing timing")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("overrides", nargs="*", help="model.key=value overrides, e.g. model.backbone.dcn_stages=[]")


def run(args) -> int:
    import json

    import torch

    from ..engine.benchmark import run_benchmark
    from ._args import load_sized_model, parse_size

    if args.threads:
        torch.set_num_threads(args.threads)
    model = load_sized_model(args.model, size=args.size, overrides=args.overrides, runtime=args.runtime)
    w, h = parse_size(args.image, option="--image") if args.image else (model.cfg.input.width, model.cfg.input.height)
    result = run_benchmark(model, width=w, height=h, repeats=args.repeats, warmup=args.warmup,
                           detections=args.detections)
    result["overrides"] = list(args.overrides)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{result['model']} at {result['size']} ({'trained' if result['trained'] else 'untrained'}), "
          f"{result['threads']} threads, {result['machine']}")
    caps = " ".join(f"{k}={v}" for k, v in result["isa_caps"].items())
    print(f"CPU: {result['cpu']}, vector ISA {result['isa_cpu']}{' with VNNI' if result['vnni'] else ''}; "
          f"kernels ran {result['isa']}" + (f" ({caps})" if caps else "")
          + " -- compare timings only with the same CPU and ISA")
    print(f"{'stage':<18} {'median ms':>10} {'p10':>8} {'p90':>8}")
    for k, v in result["spread"].items():
        print(f"{k:<18} {v['median']:>10.2f} {v['p10']:>8.2f} {v['p90']:>8.2f}")
    print(f"end to end: {result['fps']:.1f} FPS; {result['gflop']:.2f} GFLOP; matmul {result['matmul_gflops']:.1f} "
          f"GFLOP/s -> arithmetic limit {result['limit_ms']:.1f} ms; limit fraction {result['limit_fraction']:.3f} "
          f"(network alone {result['network_limit_fraction']:.3f}); achieved {result['achieved_gflops']:.0f} GFLOP/s "
          f"vs a large 3x3 conv's {result['conv_gflops']:.0f} (fraction {result['conv_limit_fraction']:.3f}); "
          f"FF-NMS - Fast NMS at n=200: "
          f"{result['ff_minus_fast_nms_ms']:.3f} ms")
    return 0
