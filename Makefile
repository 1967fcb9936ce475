# sweepmap: make demo | make test | make bench | make check | make install
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
DEMO   := demo-out

.PHONY: install demo test bench check golden clean

# OpenBLAS picks its kernels by CPU, and their last bits differ (an AVX-512 Xeon's SkylakeX
# kernels against an AMD EPYC's): one kernel family on every x86-64 machine keeps results,
# and the golden replays, bit for bit the same across them (docs/golden.md)
ifeq ($(shell uname -m),x86_64)
export OPENBLAS_CORETYPE ?= Haswell
endif

install: $(STAMP)

# The venv holds exactly the tested versions: constraints.txt pins every package.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[dev,bench]'
	touch $(STAMP)

# the demo's IMU (device_seed 1) is first calibrated in the field routine, as a user would
demo: install
	$(BIN)/sweepmap simulate calibration --out $(DEMO)/calibration-session --seed 1 --overwrite
	$(BIN)/sweepmap calibrate $(DEMO)/calibration-session --out $(DEMO)/calibration.toml
	$(BIN)/sweepmap simulate pinpoint --out $(DEMO)/session --seed 1 --overwrite
	$(BIN)/sweepmap inspect $(DEMO)/session
	$(BIN)/sweepmap process $(DEMO)/session --out $(DEMO)/results --calibration $(DEMO)/calibration.toml

test: install
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup

bench: install
	$(BIN)/python benchmarks/run.py --out BENCHMARKS.md

# golden replays (docs/golden.md): rewrite tests/golden/expected/, then review the diff and commit it
golden: install
	$(BIN)/python tests/golden/replay.py --update

check: install
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/mypy

clean:
	rm -rf $(VENV) $(DEMO) .pytest_cache .mypy_cache .ruff_cache
