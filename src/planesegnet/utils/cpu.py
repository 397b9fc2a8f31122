"""The CPU a timing ran on: model name and vector ISA, and the environment caps that lower the ISA the kernels use,
so that numbers from an AVX-512 machine are never compared with an AVX2 laptop's by mistake.

    info = cpu_info()                 # reads /proc/cpuinfo (Linux); elsewhere the model name from platform
    info.model, info.isa, info.vnni   # 'AMD EPYC 7551 32-Core Processor', 'AVX2', False
    kernel_isa(info, runtime="torch") # what torch's kernels use here: the CPU's ISA lowered by any cap below

Caps (set before the process starts; `make test` runs the numeric tests once more with them):
    ONEDNN_MAX_CPU_ISA (or DNNL_…)  oneDNN: torch's convolutions     AVX2, AVX512_CORE, ...
    MKL_ENABLE_INSTRUCTIONS         MKL: torch's matmuls             AVX2, AVX512, ...
    ATEN_CPU_CAPABILITY             torch's own vectorised ops      default, avx2, avx512
onnxruntime's kernels (MLAS) choose by CPUID and have no such cap: for ``runtime="onnx"`` the CPU's ISA is what runs.
"""
from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Optional

ISA_ORDER = ("other", "AVX2", "AVX-512")  # the classes reported, lowest first
CAP_VARIABLES = ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS", "ATEN_CPU_CAPABILITY")


@dataclass(frozen=True)
class CpuInfo:
    model: str  # "Intel(R) Xeon(R) Processor @ 2.60GHz"; the architecture where the model name is unknown
    isa: str  # "AVX-512" (avx512f), "AVX2" (avx2 + fma) or "other" (older x86, ARM, ...)
    vnni: bool  # int8 dot products in one instruction (AVX-512 VNNI, AVX-VNNI); without it int8 gains no speed

    def describe(self) -> str:
        return f"{self.model} ({self.isa}{', VNNI' if self.vnni else ''})"


def vector_isa(flags) -> str:
    """/proc/cpuinfo flags (an iterable of lower-case names) -> 'AVX-512', 'AVX2' or 'other'."""
    flags = set(flags)
    if "avx512f" in flags:
        return "AVX-512"
    if {"avx2", "fma"} <= flags:
        return "AVX2"
    return "other"


def parse_cpuinfo(text: str) -> CpuInfo:
    """The first processor block of a /proc/cpuinfo text -> CpuInfo (every core of a machine is the same model)."""
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break  # end of the first processor's block
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip().lower(), value.strip())
    flags = fields.get("flags", fields.get("features", "")).lower().split()
    model = fields.get("model name") or fields.get("cpu model") or fields.get("hardware") or platform.machine()
    return CpuInfo(model=" ".join(model.split()) or "unknown CPU", isa=vector_isa(flags),
                   vnni=bool({"avx512_vnni", "avx_vnni"} & set(flags)))


def cpu_info(path: str = "/proc/cpuinfo") -> CpuInfo:
    """This machine's CpuInfo; without a readable /proc/cpuinfo (macOS, Windows) the model from platform, ISA
    'other' (unknown)."""
    try:
        return parse_cpuinfo(Path(path).read_text(errors="replace"))
    except OSError:
        return CpuInfo(model=platform.processor() or platform.machine() or "unknown CPU", isa="other", vnni=False)


def isa_caps(env: Optional[Mapping[str, str]] = None) -> dict[str, str]:
    """The ISA caps set in ``env`` (default: this process's environment), by variable name."""
    env = os.environ if env is None else env
    return {k: env[k] for k in CAP_VARIABLES if env.get(k)}


def _cap_class(variable: str, value: str) -> Optional[str]:
    """One cap's value -> the ISA class it allows at most (None: no cap, e.g. ALL / DEFAULT for oneDNN)."""
    v = value.strip().upper()
    if variable == "ATEN_CPU_CAPABILITY":
        return {"DEFAULT": "other", "AVX2": "AVX2", "AVX512": "AVX-512"}.get(v)
    if v in ("", "ALL", "DEFAULT"):
        return None
    if v.startswith(("AVX512", "AVX10")):  # AVX512_CORE, AVX512_CORE_VNNI, AVX10_1_512_AMX, ... / MKL's AVX512
        return "AVX-512"
    if v.startswith("AVX2"):  # AVX2, AVX2_VNNI, AVX2_VNNI_2
        return "AVX2"
    return "other"  # SSE41, AVX


def kernel_isa(info: CpuInfo, *, runtime: str = "torch", env: Optional[Mapping[str, str]] = None) -> str:
    """The ISA class the run's heavy kernels use: the CPU's, lowered by the lowest cap that applies to ``runtime``
    (torch: all of CAP_VARIABLES; onnx: none, MLAS has no cap)."""
    if runtime != "torch":
        return info.isa
    rank = ISA_ORDER.index(info.isa)
    for variable, value in isa_caps(env).items():
        cap = _cap_class(variable, value)
        if cap is not None:
            rank = min(rank, ISA_ORDER.index(cap))
    return ISA_ORDER[rank]
