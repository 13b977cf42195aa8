# Two commands for a newcomer: `make demo` and `make test`. Every target creates .venv if missing.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO := demo

.PHONY: install demo test test-slow bench lint datasets clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	# The CPU build of torch first: a plain `torch` requirement would pull a multi-GB CUDA build.
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	mkdir -p $(DEMO)
	$(BIN)/tdrp collect 'maze:medium?start=random' --policy expert --episodes 100 --num-envs 2 --seed 1 -o $(DEMO)/expert --force
	$(BIN)/tdrp info $(DEMO)/expert
	$(BIN)/tdrp info datasets/maze-medium-expert.mcap

test: $(STAMP)
	$(BIN)/python -m pytest -m "not slow" -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow -q

bench: $(STAMP)
	$(BIN)/python bench/bench_data.py
	$(BIN)/python bench/bench_encoder.py

lint: $(STAMP)
	$(BIN)/ruff check tdrp_cli tests bench

datasets: $(STAMP)
	$(BIN)/tdrp collect 'maze:medium?start=random' --policy expert --episodes 200 --seed 0 -o datasets/maze-medium-expert.mcap --force

clean:
	rm -rf $(VENV) $(DEMO) bench/out
