# `make run` and `make test` are the two commands a new user needs; both set up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Fig. 27: the closed loop, every service including the avoidance controller.
SCENARIO ?= sim/scenarios/paper/fig27.toml

.PHONY: run test lint typecheck pytest bench eval clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# The CPU wheel on this machine; a plain `torch` would pull a multi-gigabyte CUDA build.
	$(BIN)/python -m pip install --quiet "torch==2.13.0"
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/dynobs run $(SCENARIO)

test: $(STAMP) lint typecheck pytest

lint: $(STAMP)
	$(BIN)/ruff check .

typecheck: $(STAMP)
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/dynobs bench --json bench-results.json

# The README's tables: the test suites only (docs/evaluation.md); nothing is fitted on them.
EVAL_SUITES := paper rotation crossing long-edge turning
eval: $(STAMP)
	for s in $(EVAL_SUITES); do \
		$(BIN)/dynobs eval --suite $$s --json docs/eval/$$s/eval.json --report docs/eval/$$s || exit 1; \
	done
	for seed in 2 3; do \
		$(BIN)/dynobs eval --suite random --count 100 --seed $$seed \
			--json docs/eval/random-$$seed/eval.json --report docs/eval/random-$$seed || exit 1; \
	done
	# Collisions over 200 random goal-driven scenes, and the everything-static controller's.
	for seed in 2 3; do \
		$(BIN)/dynobs eval --suite goal --count 100 --seed $$seed \
			--json docs/eval/goal-$$seed/eval.json --report docs/eval/goal-$$seed || exit 1; \
		$(BIN)/dynobs eval --suite goal --count 100 --seed $$seed --treat-all-static \
			--json docs/eval/goal-$$seed/all-static.json || exit 1; \
	done

clean:
	rm -rf $(VENV) .mypy_cache .pytest_cache .ruff_cache
