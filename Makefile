VENV ?= .venv
PY := $(VENV)/bin/python
# make run needs the package's core alone (pyproject.toml: what the main job imports); make test
# adds every extra, the test tools and the SB3 and video extras (torch: most of the install's
# time); make test-slow adds Ray, which only slow tests use; one venv, one lock file.
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test
SLOW_STAMP := $(VENV)/.installed-slow
# The BCQ comparison's own venv: d3rlpy 2.8.1 pins gymnasium 1.0.0, the core takes the newest.
BENCH_VENV ?= .venv-bench
BENCH_PY := $(BENCH_VENV)/bin/python
BENCH_STAMP := $(BENCH_VENV)/.installed

.PHONY: run test test-slow bench-env bench-online bench-bcq bench-gpu clean

$(STAMP): pyproject.toml requirements.lock
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -e .
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -e ".[all,test,sb3,video]"
	touch $(TEST_STAMP)

$(SLOW_STAMP): $(TEST_STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -e ".[ray]"
	touch $(SLOW_STAMP)

$(BENCH_STAMP): pyproject.toml
	python3 -m venv $(BENCH_VENV)
	$(BENCH_PY) -m pip install -q --upgrade pip
	$(BENCH_PY) -m pip install -q -e ".[bench]"
	touch $(BENCH_STAMP)

run: $(STAMP)
	$(VENV)/bin/mbmarl run --overwrite

test: $(TEST_STAMP)
	$(VENV)/bin/ruff check src tests benchmarks examples
	$(VENV)/bin/pytest -n 2 --dist loadfile -m "not slow"

# The tests marked slow (a minute or more each: Ray, the SIGKILL resumes, the GPU script), with
# XLA's own CPU fusion emitters (tests/conftest.py picks the faster-compiling older ones unless
# told): their long trainings check bit-identity across program shapes as the library compiles.
test-slow: $(SLOW_STAMP)
	XLA_FLAGS="$(XLA_FLAGS) --xla_cpu_use_fusion_emitters=true" $(VENV)/bin/pytest -n 2 --dist loadfile -m slow

# Plume environment agent-steps per second (benchmarks/bench_env.py).
bench-env: $(STAMP)
	$(PY) benchmarks/bench_env.py --json

# Online phase (selector training) agent-steps per second (benchmarks/bench_online.py).
bench-online: $(STAMP)
	$(PY) benchmarks/bench_online.py --json

# Optional: our BCQ vs d3rlpy's (benchmarks/bench_bcq.py), in .venv-bench with the 'bench'
# extra (d3rlpy, CPU torch); .venv is left as it is.
bench-bcq: $(BENCH_STAMP)
	$(BENCH_PY) benchmarks/bench_bcq.py --json

# All three benchmarks in one call on whatever device JAX sees (made for a GPU machine), one
# compact JSON line each (benchmarks/gpu.sh; no set-up step: it uses .venv/bin/python if there,
# else python3 with src/ on the path; PYTHON=... to choose; MBMARL_BENCH_TINY=1 for a smoke run).
bench-gpu:
	bash benchmarks/gpu.sh

clean:
	rm -rf $(VENV) $(BENCH_VENV) runs .pytest_cache
