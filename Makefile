VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test bench-bcq clean

$(STAMP): pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[test]"
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/mbmarl run --overwrite

test: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/pytest

# Optional: installs the 'bench' extra (d3rlpy, CPU torch) into .venv, then compares BCQ speed.
bench-bcq: $(STAMP)
	$(PY) -m pip install -q -e ".[test,bench]"
	$(VENV)/bin/mbmarl bench bcq

clean:
	rm -rf $(VENV) runs .pytest_cache
