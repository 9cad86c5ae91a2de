# maprecog: `make run` recognises a bundled log against the bundled maps; `make test` runs the tests.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.bench-installed

.PHONY: run test lint maps report bench race clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/maprecog run --maps maps/ --scans scans/study.csv

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check maprecog cli tests scripts benchmarks

maps: $(STAMP)
	$(BIN)/python scripts/make_environments.py

$(BENCH_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	touch $(BENCH_STAMP)

bench: $(BENCH_STAMP)
	$(BIN)/python benchmarks/bench.py

race: $(BENCH_STAMP)
	$(BIN)/python benchmarks/race.py

report: $(STAMP)
	$(BIN)/python scripts/paper_report.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
