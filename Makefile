# vinelpr: two commands on a fresh machine.
#   make demo   set up .venv and run the main job on the simulated vineyard
#   make test   set up .venv and run the test suite
#   make docs-check   the README's copies of program output equal the committed files

PYTHON ?= python3
VENV   ?= .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.vinelpr-installed
TORCH_VERSION ?= 2.13.0

.PHONY: setup demo test test-all lint format bench docs-check clean clean-all

$(STAMP): pyproject.toml
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	@$(VPY) -c "import torch" 2>/dev/null || $(VPY) -m pip install "torch==$(TORCH_VERSION)"
	$(VPY) -m pip install -e ".[dev]"
	@touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(VENV)/bin/vinelpr demo

test: setup
	$(VPY) -m pytest

test-all: setup
	$(VPY) -m pytest -m ""

lint: setup
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

format: setup
	$(VENV)/bin/ruff format src tests benchmarks
	$(VENV)/bin/ruff check --fix src tests benchmarks

bench: setup
	$(VPY) -m pip install -e ".[dev,bench]" || echo "optional benchmark extras unavailable; comparators will be skipped"
	$(VPY) benchmarks/bench_sparse.py

docs-check:
	$(PYTHON) docs/readme_blocks.py

# What a user made (runs/, the cache of preprocessed clouds) survives `make clean`.
CACHE_DIR ?= $(or $(VINELPR_CACHE_DIR),$(HOME)/.cache/vinelpr)

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build dist src/*.egg-info
	@runs=$$(du -sh runs 2>/dev/null | cut -f1); cache=$$(du -sh "$(CACHE_DIR)" 2>/dev/null | cut -f1); \
	echo "removed $(VENV) and build files; kept runs/ ($${runs:-absent}) and the cache $(CACHE_DIR) ($${cache:-absent}); make clean-all removes them too"

clean-all:
	rm -rf runs "$(CACHE_DIR)"
	@echo "removed runs/ and the cache $(CACHE_DIR)"
	@$(MAKE) --no-print-directory clean
