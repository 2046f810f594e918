# The README's two commands: `make run` (main job) and `make test` (tests). Both set up first.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.setup-stamp
PLUGINS := $(sort $(wildcard plugins/*/pyproject.toml))
RUN_CONFIG ?= configs/sim.yaml
PYTEST_ARGS ?= -m "not slow"

.PHONY: setup run test test-slow lint typecheck clean

setup: $(STAMP)

$(STAMP): pyproject.toml $(PLUGINS) tools/setup_env.sh tools/setup_vulkan.sh
	bash tools/setup_env.sh "$(PY)" "$(VENV)"
	@touch $@

run: setup
	$(BIN)/dvs-hw run $(RUN_CONFIG)

lint: setup
	$(BIN)/ruff check dvs_hw plugins tests tools

typecheck: setup
	$(BIN)/mypy

test: setup lint typecheck
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The suites marked slow (full-length SAPIEN runs, determinism checks); .ci/run runs them too.
test-slow: setup
	$(BIN)/python -m pytest -m slow

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache runs
