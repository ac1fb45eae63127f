# UnVAIL-ROS developer entry points (GNU make). Everything runs through .venv/bin/... so no
# `source` is needed. The ROS wheels' .pth bootstrapper re-executes each python once with
# LD_LIBRARY_PATH set; that is expected and harmless here.
#
#   make .venv      create/update the venv (re-runs when requirements.txt or pyproject.toml change)
#   make test       lint and typecheck, then the whole pytest suite (PYTEST_ARGS="-k foo")
#   make lint       ruff only
#   make typecheck  mypy only (strict; configured in pyproject.toml)
#   make ray        the optional Ray extra (`unvail sweep --backend ray`); `make test` installs it
#   make rl         the optional RL extra (stable-baselines3, the PPO baseline); so does `make test`
#   make demo       a short run of the emulator (`unvail demo`)
#   make reproduce  the paper's experiments (`unvail reproduce`)
#   make bench      every benchmarks/*.py
#   make clean      remove generated outputs (keeps the venv); make distclean removes it too

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DELETE_ON_ERROR:
.DEFAULT_GOAL := test

PYTHON_BOOTSTRAP ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.unvail-installed
RAY_STAMP := $(VENV)/.unvail-ray-installed
RL_STAMP := $(VENV)/.unvail-rl-installed
TEST_TIMEOUT_S ?= 900
PYTEST_ARGS ?=

.PHONY: venv .venv ray rl test lint typecheck demo reproduce bench clean distclean

venv .venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || { $(PYTHON_BOOTSTRAP) -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
		|| { echo "make: $(PYTHON_BOOTSTRAP) is older than Python 3.11; set PYTHON_BOOTSTRAP=" >&2; \
		exit 1; }; $(PYTHON_BOOTSTRAP) -m venv $(VENV); }
	$(PY) -m pip install -qq -r requirements.txt
	$(PY) -m pip install -qq --no-deps -e .
	@touch $@

# The Ray extra, exact versions (pip install ".[ray]" resolves to the same here). The test suite
# runs the sweep on a real local Ray instance, so `make test` installs it rather than skip.
ray: $(RAY_STAMP)

$(RAY_STAMP): requirements-ray.txt $(STAMP)
	$(PY) -m pip install -qq -r requirements-ray.txt
	@touch $@

# The RL extra (stable-baselines3), likewise installed by `make test`.
rl: $(RL_STAMP)

$(RL_STAMP): requirements-rl.txt $(STAMP)
	$(PY) -m pip install -qq -r requirements-rl.txt
	@touch $@

lint: $(STAMP)
	$(VENV)/bin/ruff check .

# mypy, strict, over the packages named in pyproject.toml's [tool.mypy].
typecheck: $(STAMP)
	$(VENV)/bin/mypy

# pytest's exit code 5 means it collected no test: report it as a failure, never as success.
test: $(STAMP) $(RAY_STAMP) $(RL_STAMP) lint typecheck
	@rc=0; timeout -k 10 $(TEST_TIMEOUT_S) $(PY) -m pytest $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests (exit 5)" >&2; fi; \
	if [ $$rc -eq 124 ]; then echo "make test: pytest exceeded $(TEST_TIMEOUT_S) s" >&2; fi; \
	exit $$rc

demo: $(STAMP)
	$(VENV)/bin/unvail demo

reproduce: $(STAMP)
	$(VENV)/bin/unvail reproduce

bench: $(STAMP)
	@shopt -s nullglob; files=(benchmarks/*.py); \
	if [ $${#files[@]} -eq 0 ]; then echo "make bench: no benchmarks/*.py" >&2; exit 1; fi; \
	for f in "$${files[@]}"; do echo "== $$f"; $(PY) "$$f"; done

clean:
	rm -rf build install log runs out .pytest_cache .ruff_cache .mypy_cache
	find . -path ./$(VENV) -prune -o \( -name __pycache__ -o -name '*.egg-info' \) \
		-type d -print0 | xargs -0 rm -rf

distclean: clean
	rm -rf $(VENV)
