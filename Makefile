# The two commands: `make demo` and `make test`. Both set everything up on a fresh machine
# (Python 3.11 + pip + git) and are fast when it is already set up.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed
WS_STAMP := ros2_ws/install/.selftrig-built
PKG := src/selftrig_ros
PKG_INPUTS := $(PKG)/setup.py $(PKG)/setup.cfg $(PKG)/package.xml $(wildcard $(PKG)/config/*) $(wildcard $(PKG)/config/problems/*) $(wildcard $(PKG)/config/training/*) \
              $(wildcard $(PKG)/launch/*) $(wildcard models/*)
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_LOG_DIR ?= $(CURDIR)/build/ros_log
export MPLBACKEND := Agg

.PHONY: setup lint demo test test-fast bench faults soak flake clean-clones train clean

KERNELS_STAMP := $(VENV)/.decision-kernels-compiled
KERNELS := $(PKG)/selftrig_ros/core/dp/kernels.py

setup: $(STAMP) $(WS_STAMP) $(KERNELS_STAMP)

$(STAMP): requirements.txt $(PKG)/setup.py
	@command -v $(PYTHON) >/dev/null || { echo "error: $(PYTHON) not found (the pinned wheels need CPython 3.11)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e $(PKG)
	touch $@

$(WS_STAMP): $(STAMP) $(PKG_INPUTS)
	cd ros2_ws && source ../$(VENV)/bin/activate && colcon --log-base log build --symlink-install > ../build/colcon.log 2>&1 \
	    || { cat ../build/colcon.log; exit 1; }
	touch $@

# numba compiles the decision kernels on first use (about 8 s here) into the __pycache__ next to
# kernels.py, which the nodes share through ros2_ws's symlinks; one decision with each shipped
# model fills that cache, so no node compiles at start-up. numba invalidates it when kernels.py
# changes, hence the dependency.
$(KERNELS_STAMP): $(STAMP) $(KERNELS)
	$(VENV)/bin/selftrig decide 0 0 0 --ref 1 1 > /dev/null
	$(VENV)/bin/selftrig decide 0 0 0 --ref 1 1 --config tradeoff --set cost.sampling_cost=0.05 \
	    --model models/value_net_tradeoff_s.pt > /dev/null
	touch $@

build/.dir:
	mkdir -p build && touch $@
$(WS_STAMP): | build/.dir

demo: setup
	$(VENV)/bin/selftrig demo --out runs

# Lint first (seconds): ruff (pyflakes-class errors and syntax errors) and mypy on the package;
# both configured in pyproject.toml.
lint: setup
	$(VENV)/bin/ruff check src tests benchmarks scripts
	$(VENV)/bin/mypy

test: setup lint
	$(PY) -m pytest tests -m "not faults_long"

test-fast: setup
	$(PY) -m pytest tests -m "not slow and not graph"

bench: setup
	$(PY) benchmarks/run_all.py --out benchmarks/results.json

faults: setup
	$(PY) -m pytest tests -m faults_long

# 50 start/stop cycles of every node over (start-up wait, mid-run, lockstep wait, after the run)
# x (SIGINT, SIGTERM, ros2-launch-style group SIGINT); counts in build/shutdown_soak.json.
soak: setup
	SELFTRIG_SOAK_CYCLES=$${SELFTRIG_SOAK_CYCLES:-50} $(PY) -m pytest tests/test_shutdown.py -k soak -s -q

# The graph tests RUNS times in a row beside HOG busy-looping processes; per-test counts in build/flake.json.
flake: setup
	$(PY) benchmarks/flake.py --runs $${RUNS:-10} --hog $${HOG:-1} $${FLAKE_TESTS:-tests/test_graph.py tests/test_graph_startup.py}

# What CI does on a landing, RUNS times in a row: a fresh clone of HEAD, `bash .ci/run`; build/clean_clones.json.
clean-clones:
	python3 benchmarks/clean_clones.py --runs $${RUNS:-10}

train: setup
	$(VENV)/bin/selftrig train --out models

clean:
	rm -rf ros2_ws/build ros2_ws/install ros2_ws/log build runs
