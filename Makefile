# Two commands on a fresh machine: `make demo` (the main job) and `make test`.
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: demo docs numbers test bench setup clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first, pinned: the CPU wheel on local disk; a bare `torch` would pull a CUDA build.
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

# The main job; its outputs go to the git-ignored runs/ (the committed docs stay as they are).
demo: $(STAMP)
	mkdir -p runs
	$(BIN)/piston compare --json runs/compare.json --plot runs/compare.png

# Regenerates the committed comparison (docs/compare.json, docs/compare.png) that README quotes.
docs: $(STAMP)
	$(BIN)/piston compare --json docs/compare.json --plot docs/compare.png

# Reruns every command whose numbers the README quotes for the default sensor (about an hour; outputs in runs/regenerate/).
numbers: $(STAMP)
	scripts/regenerate_numbers.sh

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q --durations=15 --timeout=1200

# About half an hour on the 2-core machine (docs/PERFORMANCE.md records each run's duration): regenerates
# docs/performance.json and docs/PERFORMANCE.md.
bench: $(STAMP)
	$(BIN)/piston bench --json docs/performance.json --markdown docs/PERFORMANCE.md

clean:
	rm -rf $(VENV) build *.egg-info
