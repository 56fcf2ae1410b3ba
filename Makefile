# `make demo` and `make test` each do the whole set-up on a fresh machine (see scripts/setup.sh).
VENV  := .venv
PY    := $(VENV)/bin/python
STAMP := $(VENV)/.setup-stamp
DEMO  ?= demo_out

.PHONY: setup demo test test-fast lint bench docs clean

$(STAMP): scripts/setup.sh requirements.txt pyproject.toml
	bash scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	bash scripts/demo.sh $(DEMO)

# Lint and format check, the documentation build, then every test (slow end-to-end ones included).
test: $(STAMP) lint docs
	$(PY) -m pytest -q

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

bench: $(STAMP)
	$(PY) benchmarks/bench_representations.py
	$(PY) benchmarks/bench_channel.py
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_cjepa.py
	$(PY) benchmarks/bench_wjepa.py
	$(PY) benchmarks/bench_closed_loop.py
	$(PY) benchmarks/results.py          # benchmarks/results/*.json -> benchmarks/RESULTS.md

# The documentation site (docs/, API reference from the docstrings) into build/site; fails on any warning.
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(PY) -m mkdocs build --strict -d build/site

clean:
	rm -rf $(DEMO) .pytest_cache .hypothesis build/site
