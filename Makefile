# curbkit: `make run` runs the main job on the built-in drive, `make test` runs the tests.
# Both bootstrap .venv from environment.txt and install the system library open3d needs.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
PRESET ?= default
SEED   ?= 0
SUDO   := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: run test lint format bootstrap system-deps benchmarks notebooks docs clean

run: $(STAMP)
	$(BIN)/python -m curbkit run --preset $(PRESET) --seed $(SEED)

test: lint
	CURBKIT_PRESET=ci $(BIN)/python -m pytest tests --nbmake notebooks

# ruff (lint + format check) and the import-linter contracts of pyproject.toml (the dependency rule)
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports --no-cache

format: $(STAMP)
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bootstrap: $(STAMP)

# open3d's wheel links against libusb-1.0 (and libgomp), which slim images lack.
system-deps:
	@if ! ldconfig -p | grep -q 'libusb-1.0.so.0' || ! ldconfig -p | grep -q 'libgomp.so.1'; then \
		echo "open3d needs libusb-1.0-0 and libgomp1; installing them with: $(SUDO) apt-get install libusb-1.0-0 libgomp1"; \
		$(SUDO) apt-get update -qq && $(SUDO) apt-get install -y -qq --no-install-recommends libusb-1.0-0 libgomp1; \
	fi

$(STAMP): environment.txt pyproject.toml | system-deps
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (Python 3.11 is needed)"; exit 1; }
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
		echo "error: curbkit's pins are for Python 3.11; $(PYTHON) is $$($(PYTHON) -V 2>&1) (make PYTHON=python3.11 ...)"; exit 1; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -r environment.txt
	$(BIN)/python -m pip install -q --no-deps -e .
	$(BIN)/python -c "import open3d, rerun, torch, cv2; print('environment ok: open3d', open3d.__version__, 'rerun', rerun.__version__, 'torch', torch.__version__)"
	touch $(STAMP)

benchmarks: $(STAMP)
	$(BIN)/python benchmarks/bench_camera.py
	$(BIN)/python benchmarks/bench_generate.py

notebooks: $(STAMP)
	$(BIN)/jupyter lab notebooks

# the README's picture and the notebooks rendered to docs/notebooks/*.html in their default mode,
# with their times in docs/notebooks/times.json, from the main job's outputs (run `make run` first)
docs: $(STAMP)
	$(BIN)/python docs/figures.py
	$(BIN)/python docs/render_notebooks.py

clean:
	rm -rf outputs .pytest_cache
