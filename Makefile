# The two commands of the README: `make demo` and `make test`. Both build .venv/ first.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements.stamp

.PHONY: venv test lint format demo bench extension clean

venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	$(PY) -m pip install --quiet --no-deps mediapipe==0.10.14
	$(PY) -m pip install --quiet --no-deps -e .
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q tests $(PYTEST_ARGS)

# ruff's lint rules and formatting (pyproject.toml), and no development-history wording
lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) tools/check_wording.py

format: $(STAMP)
	$(PY) -m ruff check --fix .
	$(PY) -m ruff format .

demo: $(STAMP)
	$(PY) -m pipeline demo --out out/demo

bench: $(STAMP)
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

# Builds the Blender extension zip into dist/ and validates it with Blender's own tool.
BL_EXT := $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py

extension: $(STAMP)
	rm -rf dist && mkdir -p dist
	$(PY) $(BL_EXT) build --source-dir . --output-dir dist
	$(PY) $(BL_EXT) validate dist/*.zip

clean:
	rm -rf out dist build .pytest_cache
