"""`planeseg bench` names the CPU and the vector ISA its kernels ran with (utils/cpu.py), from /proc/cpuinfo text
and the environment's ISA caps; here on fake cpuinfo strings, so the test means the same on every machine."""
import json

import pytest

from planesegnet.cli import main
from planesegnet.utils.cpu import CpuInfo, isa_caps, kernel_isa, parse_cpuinfo, vector_isa

# first processor blocks of real /proc/cpuinfo files (flags shortened), and a second block that must be ignored
ZEN1 = """processor	: 0
vendor_id	: AuthenticAMD
model name	: AMD EPYC 7551 32-Core Processor
flags		: fpu vme sse sse2 ssse3 fma cx16 sse4_1 sse4_2 movbe popcnt aes xsave avx f16c avx2 bmi2 sha_ni

processor	: 1
model name	: Something Else
flags		: avx512f avx512_vnni
"""
XEON = """processor	: 0
model name	: Intel(R) Xeon(R) Processor @ 2.60GHz
flags		: fpu sse sse2 avx fma avx2 avx512f avx512dq avx512cd avx512bw avx512vl avx512_vnni
"""
OLD_X86 = """processor	: 0
model name	: Intel(R) Core(TM) i7 CPU         920  @ 2.67GHz
flags		: fpu sse sse2 ssse3 sse4_1 sse4_2 popcnt
"""
ARM = """processor	: 0
BogoMIPS	: 50.00
Features	: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm
CPU implementer	: 0x41
"""


def test_cpuinfo_gives_model_and_isa():
    zen = parse_cpuinfo(ZEN1)
    assert zen == CpuInfo(model="AMD EPYC 7551 32-Core Processor", isa="AVX2", vnni=False)  # first block only
    assert parse_cpuinfo(XEON) == CpuInfo(model="Intel(R) Xeon(R) Processor @ 2.60GHz", isa="AVX-512", vnni=True)
    old = parse_cpuinfo(OLD_X86)
    assert old.isa == "other" and old.model == "Intel(R) Core(TM) i7 CPU 920 @ 2.67GHz"  # spaces collapsed
    arm = parse_cpuinfo(ARM)
    assert arm.isa == "other" and not arm.vnni and arm.model  # no model name line: the architecture stands in
    assert vector_isa(["avx2"]) == "other"  # AVX2 without FMA (some early VIA / emulated CPUs) is not the AVX2 class
    assert "AVX2" in zen.describe() and "VNNI" in parse_cpuinfo(XEON).describe()


def test_caps_lower_the_kernel_isa_for_torch_only():
    xeon = parse_cpuinfo(XEON)
    assert kernel_isa(xeon, env={}) == "AVX-512"
    assert kernel_isa(xeon, env={"ONEDNN_MAX_CPU_ISA": "AVX2"}) == "AVX2"
    assert kernel_isa(xeon, env={"DNNL_MAX_CPU_ISA": "AVX512_CORE_VNNI"}) == "AVX-512"
    assert kernel_isa(xeon, env={"ONEDNN_MAX_CPU_ISA": "ALL", "MKL_ENABLE_INSTRUCTIONS": "AVX2"}) == "AVX2"
    assert kernel_isa(xeon, env={"ATEN_CPU_CAPABILITY": "default"}) == "other"
    assert kernel_isa(xeon, env={"ONEDNN_MAX_CPU_ISA": "AVX2"}, runtime="onnx") == "AVX-512"  # MLAS has no cap
    # a cap never raises the ISA above the CPU's
    assert kernel_isa(parse_cpuinfo(ZEN1), env={"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}) == "AVX2"
    assert isa_caps({"ONEDNN_MAX_CPU_ISA": "AVX2", "PATH": "/bin", "MKL_ENABLE_INSTRUCTIONS": ""}) == {
        "ONEDNN_MAX_CPU_ISA": "AVX2"}


@pytest.fixture
def fake_zen1(monkeypatch):
    """bench on a pretend Zen 1 with oneDNN capped; machine peaks measured small (not what this test is about)."""
    from planesegnet.engine import benchmark

    matmul, conv = benchmark.matmul_gflops, benchmark.conv_gflops
    monkeypatch.setattr(benchmark, "matmul_gflops", lambda: matmul(n=128, repeats=1))
    monkeypatch.setattr(benchmark, "conv_gflops", lambda: conv(channels=16, size=16, repeats=1))
    monkeypatch.setattr(benchmark, "cpu_info", lambda: parse_cpuinfo(ZEN1))
    for name in ("DNNL_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS", "ATEN_CPU_CAPABILITY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")


def test_bench_text_and_json_name_the_cpu_and_isa(fake_zen1, capsys):
    args = ["bench", "--model", "planesegnet_lite", "--size", "128x96", "--repeats", "1", "--warmup", "0",
            "--detections", "5", "model.backbone.pretrained=null"]
    assert main(args + ["--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["cpu"] == "AMD EPYC 7551 32-Core Processor" and result["isa"] == "AVX2"
    assert result["isa_cpu"] == "AVX2" and result["vnni"] is False
    assert result["isa_caps"] == {"ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "CPU: AMD EPYC 7551 32-Core Processor, vector ISA AVX2" in text and "ONEDNN_MAX_CPU_ISA=AVX2" in text


def test_bench_times_the_stages_of_a_protonet_with_the_c2_skip(capsys):
    # the stage split feeds ProtoNet the backbone's C2 when it has the skip (model.protonet.skip_c2)
    args = ["bench", "--model", "planesegnet_lite", "--size", "128x96", "--repeats", "1", "--warmup", "0",
            "--detections", "5", "model.backbone.pretrained=null", "model.protonet.skip_c2=true", "--json"]
    assert main(args) == 0
    result = json.loads(capsys.readouterr().out)
    assert {"backbone", "fpn", "heads_protonet", "network"} <= set(result["ms"])
