# The two commands of the README. Both set up the machine first (idempotent).
.PHONY: setup demo test

setup:
	@bash scripts/setup_env.sh

## make demo: set up, then run the main job on the built-in default (sim drawer-open).
demo: setup
	MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python scripts/demo.py

## make test: set up, then run the test suite.
test: setup
	MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python -m pytest -q tests
