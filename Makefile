# Two commands for a fresh machine: `make demo` and `make test`. Both create .venv if it is missing.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

# Reproducible installs: every pip install here takes -c constraints.txt, the exact version of every package
# (dependencies of dependencies too) as CI tested them. `make lock` refreshes it: it resolves pyproject.toml's
# dependencies (with the test and onnx extras, torch and the optional open3d) from nothing in a throwaway venv
# and rewrites the file, so a dependency added to pyproject.toml is picked up as it is. Commit the new file.
CONSTRAINTS := constraints.txt

.PHONY: demo test install open3d lock clean

$(STAMP): pyproject.toml $(CONSTRAINTS)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip -c $(CONSTRAINTS)
	# torch first: on these machines 2.13.0 resolves to the CPU build (a bare `torch` pulls CUDA)
	$(PY) -m pip install -q torch==2.13.0 -c $(CONSTRAINTS)
	$(PY) -m pip install -q -e '.[test]' -c $(CONSTRAINTS)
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
	$(PY) -m pip install -q open3d -c $(CONSTRAINTS)

# pip freeze of the throwaway venv without the project itself; local version labels (torch's +cpu) dropped, so
# that torch==2.13.0 matches the CPU build here and the plain build elsewhere
lock:
	@set -e; tmp=$$(mktemp -d); trap 'rm -rf "$$tmp"' EXIT; \
	$(PYTHON) -m venv "$$tmp/venv"; \
	"$$tmp/venv/bin/python" -m pip install -q --upgrade pip; \
	"$$tmp/venv/bin/python" -m pip install -q torch==2.13.0; \
	"$$tmp/venv/bin/python" -m pip install -q '.[test,onnx]' open3d; \
	{ echo "# Exact versions of every package the Makefile installs (pip install -c $(CONSTRAINTS)), as CI tested them"; \
	  echo "# ($$("$$tmp/venv/bin/python" -c 'import platform; print("Python", platform.python_version(), platform.machine(), platform.system())')). Written by \`make lock\` (re-resolves pyproject.toml"; \
	  echo "# from nothing in a throwaway venv); never edit by hand."; \
	  "$$tmp/venv/bin/python" -m pip freeze --all | grep -viE '^planesegnet( |=|@)' | sed -E 's/\+[A-Za-z0-9.]+$$//'; \
	} > $(CONSTRAINTS).tmp; \
	mv $(CONSTRAINTS).tmp $(CONSTRAINTS); \
	echo "wrote $(CONSTRAINTS): $$(grep -vc '^#' $(CONSTRAINTS)) packages"

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info planeseg-demo
