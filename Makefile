# Two commands for a new user; both set themselves up (a local .venv, reused).
#   make demo        plan on BlockS with the shipped model (examples/plan_blocks.py)
#   make test        the test suite's main tier, on both cores (everything not marked slow)
#   make test-slow   the integration tier: the examples and the `elast` command end to end
# .ci/run runs both, in that order.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow setup lint clean
# pytest-xdist workers: both cores of this machine; each test file stays on one worker
NPROC ?= 2
PYTEST = MUJOCO_GL=egl $(BIN)/python -m pytest -q -n $(NPROC) --dist loadfile

$(STAMP): pyproject.toml setup.py elast_gym_hook.pth
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# torch first and pinned: the CPU build; a looser spec would pull a CUDA build
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[dev]"
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python examples/plan_blocks.py $(ARGS)

test: $(STAMP)
	$(PYTEST) -m "not slow" $(ARGS)

test-slow: $(STAMP)
	$(PYTEST) -m slow $(ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) out
