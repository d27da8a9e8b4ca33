# Fresh machine: `make test` or `make demo` creates .venv, installs (once), then runs.
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip install --disable-pip-version-check -q -c constraints.txt
# pytest workers: 2 matches the 2-core CI machine; override with `make test PYTEST_WORKERS=0`.
PYTEST_WORKERS ?= 2

.PHONY: install install-test lint test test-fast test-slurm demo benchmark clean

$(PY):
	$(PYTHON) -m venv $(VENV)

# One OpenCV, the headless build nerfstudio pins: nuscenes-devkit (a nerfstudio dependency) pulls opencv-python, and
# whichever of the two pip installed last owns the cv2 files. Run after every pip install of the package.
ONE_OPENCV = $(PY) -m pip uninstall --disable-pip-version-check -y -q opencv-python 2>/dev/null; \
	$(PIP) --force-reinstall --no-deps opencv-python-headless

# The Debian packages that tools/check_install.py finds missing (its argument --browser adds Chromium), installed as
# root or through sudo: libusb-1.0-0 for open3d (nerfstudio's ns-export and ns-process-data load it), chromium for
# the screenshot tests.
SYSTEM_PACKAGES = missing="$$($(PY) tools/check_install.py --missing-packages $(1))"; [ -z "$$missing" ] || \
	{ echo "installing Debian's $$missing"; $(SUDO) apt-get update -qq && \
	  $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; } || \
	echo "could not install Debian's $$missing: tools/check_install.py says what fails without it"

# Stamps make a second run install nothing; they are redone when the dependency files change.
$(VENV)/.installed: pyproject.toml constraints.txt | $(PY)
	$(PIP) -e .
	@$(ONE_OPENCV)
	@$(call SYSTEM_PACKAGES)
	@touch $@

$(VENV)/.installed-test: pyproject.toml constraints.txt $(VENV)/.installed
	$(PIP) -e ".[test]"
	@$(ONE_OPENCV)
	@$(call SYSTEM_PACKAGES,--browser)
	@touch $@

install: $(VENV)/.installed
install-test: $(VENV)/.installed-test

# ruff (pinned in the test extra) over the package, tests, benchmarks and tools; rules in pyproject.toml.
lint: $(VENV)/.installed-test
	$(VENV)/bin/ruff check nvsmask3d tests benchmarks tools

# The install check first: a missing system library or a second OpenCV is one line, not failing tests.
test: $(VENV)/.installed-test
	$(PY) tools/check_install.py --browser
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) --durations=15 tests

# The unit tests alone (no trained run, no browser, no reliability suite: the e2e marker of tests/conftest.py), a few
# minutes on a 2-core machine; `make test` runs everything.
test-fast: $(VENV)/.installed-test
	$(PY) -m pytest -q -n $(PYTEST_WORKERS) -m "not slurm and not e2e" --durations=10 tests

# The tests marked slurm, on a single-node SLURM that they start and stop (tools/slurm_local.sh); installs Debian's
# slurm-wlm and munge first when absent (as root, or through sudo).
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
test-slurm: $(VENV)/.installed-test
	@command -v sbatch >/dev/null && command -v slurmd >/dev/null && command -v munged >/dev/null || \
	  ($(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq slurm-wlm munge)
	$(PY) -m pytest -q -n 0 -m slurm --durations=5 tests

demo: $(VENV)/.installed
	$(VENV)/bin/nvsmask3d demo

# On a CUDA machine: the GPU tests (parity with gsplat, CPU-vs-GPU agreement, the two evaluation paths, the CLIP
# towers), then the benchmarks; the logs and JSON land in $(BENCH_OUT). On a CPU-only machine the GPU tests skip and
# replica_scale runs the demo instead.
# gsplat compiles its CUDA code on first use (minutes). The build is kept in $(GSPLAT_BUILD): restored before the
# run when it exists (after gsplat is installed; the restore dates gsplat's installed sources before the build so
# ninja finds nothing to do) and saved after the first use. Copy that file to a fresh machine to skip the build.
BENCH_OUT ?= benchmark-results
GSPLAT_BUILD ?= $(HOME)/.cache/nvsmask3d/gsplat_build.tgz
benchmark: $(VENV)/.installed-test
	mkdir -p $(BENCH_OUT)
	if [ -f $(GSPLAT_BUILD) ]; then $(PY) benchmarks/gsplat_build_cache.py restore $(GSPLAT_BUILD) || true; fi
	$(PY) -m pytest -q -m gpu tests 2>&1 | tee $(BENCH_OUT)/gpu-tests.txt
	if $(PY) -c "import torch, sys; sys.exit(not torch.cuda.is_available())"; then \
	  $(PY) benchmarks/gsplat_build_cache.py save $(GSPLAT_BUILD); \
	  $(PY) benchmarks/gsplat_parity.py 2>&1 | tee $(BENCH_OUT)/parity.txt; \
	  $(PY) benchmarks/clip.py --json $(BENCH_OUT)/clip.json 2>&1 | tee $(BENCH_OUT)/clip.txt; \
	  $(PY) benchmarks/visibility.py --devices cpu cuda 2>&1 | tee $(BENCH_OUT)/visibility.txt; \
	  $(PY) benchmarks/train_step.py --json $(BENCH_OUT)/train_step.json 2>&1 | tee $(BENCH_OUT)/train_step.txt; \
	  $(PY) benchmarks/replica_scale.py --paths batched one-by-one --profile \
	    --json $(BENCH_OUT)/replica_scale.json 2>&1 | tee $(BENCH_OUT)/replica_scale.txt; \
	else \
	  $(PY) benchmarks/replica_scale.py --demo --paths batched one-by-one --clip-model ViT-B-32 \
	    --clip-rate-model ViT-L-14-336 --json $(BENCH_OUT)/replica_scale.json 2>&1 | tee $(BENCH_OUT)/replica_scale.txt; \
	fi

clean:
	rm -rf $(VENV) build *.egg-info
