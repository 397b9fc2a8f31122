# Two commands for a fresh machine: `make demo` and `make test`. Both create .venv if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test install open3d clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# torch first: on these machines 2.13.0 resolves to the CPU build (a bare `torch` pulls CUDA)
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/planeseg demo

# Two passes, every failure of both shown, non-zero exit if either fails: the whole suite, then the numerically
# sensitive tests (marker `numeric`) again with the CPU kernels capped to AVX2, as a laptop without AVX-512 runs
# them, so that a tolerance that holds on one ISA only fails here and not on a user's machine. The caps are
# checked to bite (Intel Xeon, AVX-512): ONEDNN_VERBOSE=1 shows torch's convolutions as jit:avx2 instead of
# jit:avx512_core, MKL_VERBOSE=1 reports AVX2 instead of AVX-512, torch.backends.cpu.get_cpu_capability() gives
# AVX2, numpy dispatches no AVX-512 target and cv2.getCPUFeaturesLine() marks AVX512-SKX unavailable. onnxruntime
# (MLAS) has no such cap; its int8 kernels are made ISA-independent instead (engine/export.py, quantize_int8).
AVX2_CAPS := ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2 ATEN_CPU_CAPABILITY=avx2 \
             NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" OPENCV_CPU_DISABLE=AVX512F,AVX512-SKX,AVX512-CLX

test: $(STAMP)
	@status=0; \
	$(PY) -m pytest -q --durations=10 || status=1; \
	echo "== numeric tests again, CPU kernels capped to AVX2 =="; \
	$(AVX2_CAPS) $(PY) -m pytest -q -p no:cacheprovider -m "numeric and not slow" || status=1; \
	exit $$status

# optional: Open3D for the labeller benchmark's side-by-side baselines (never a dependency of the package);
# it imports only with libusb present (apt-get needs root)
open3d: $(STAMP)
	command -v apt-get >/dev/null && apt-get install -y -q libusb-1.0-0 || echo "install libusb-1.0-0 yourself"
	$(PY) -m pip install -q open3d

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info planeseg-demo
