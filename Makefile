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

# Stages the Blender extension in build/extension/ (the add-on, the pipeline, the template
# skeleton and the run-time wheels, downloaded once into build/wheels/), then builds
# dist/silhouette_mocap-0.1.0.zip and validates it with Blender's own tool (inside bpy).
extension: $(STAMP)
	$(PY) tools/build_extension.py --stage build/extension --cache build/wheels --out dist

clean:
	rm -rf out dist build .pytest_cache
