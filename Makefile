# Two commands from a fresh clone:  `make demo`  and  `make test`.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
OUT    ?= out

.PHONY: install demo paper test bench lint clean third-party-check

# torch first, pinned: on these machines the CPU wheel of 2.13.0 is on disk, while an
# unpinned torch (as stable-baselines3 would pull) downloads a CUDA build of several GB.
$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[dev]"
	touch $@

install: $(VENV)/.installed

demo: install
	$(PY) -m clutch_gym.cli demo --out $(OUT)/demo

paper: install
	$(PY) -m clutch_gym.cli paper --out $(OUT)/paper

# two workers (pytest-xdist; a test file stays on one worker, so its module fixtures are built
# once) and, through pytest-randomly, a new test order every run (the seed is printed first;
# rerun that order with `pytest --randomly-seed=N`)
test: install
	$(PY) -m pytest -n 2 --dist loadfile

bench: install
	$(PY) -m pip install -q -e ".[dev,bench]"
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_mpc.py

# the diagnosis scored on a suite a generator blind to it wrote (validation/third_party_generator,
# ~1 min to generate, ~10 min to diagnose on 2 cores)
# REPLICA=r (> 0): the same frozen cases on new campaign seeds, nothing read from them
REPLICA ?= 0
third-party-check: install
	$(PY) validation/third_party_generator/make_suite.py $(OUT)/third_party/suite_r$(REPLICA) \
	    --replica $(REPLICA)
	$(PY) -m clutch_gym.cli evaluate-diagnosis --cases $(OUT)/third_party/suite_r$(REPLICA) \
	    --out $(OUT)/third_party/scores_r$(REPLICA)

lint: install
	$(PY) -m ruff check .

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
