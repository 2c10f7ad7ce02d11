# Two set-up commands (see README.md): `make demo` runs the main job, `make test` runs the tests.
# Both create/update .venv first (scripts/setup.sh), so they work on a fresh machine.
PY := .venv/bin/python
export HF_HUB_OFFLINE := 1
export MUJOCO_GL ?= egl
# pytest-xdist workers: one per core (`make test TEST_WORKERS=0` runs in one process).
TEST_WORKERS ?= auto

.PHONY: setup demo test lint bench

setup:
	@bash scripts/setup.sh

demo: setup
	$(PY) -m geoprop_fk.cli demo

lint: setup
	$(PY) -m ruff check geoprop_fk tests benchmarks examples lerobot_policy_geoprop notebooks
	$(PY) -m ruff format --check geoprop_fk tests benchmarks examples lerobot_policy_geoprop notebooks

test: lint
	$(PY) -m pytest -q -ra -n $(TEST_WORKERS) --dist worksteal --durations=30 $(PYTEST_ARGS)

bench: setup
	for b in fk projection adapter sim calibration calibration_eye_in_hand policy evaluation training_setup; do $(PY) benchmarks/$$b.py || exit 1; done
