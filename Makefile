# cd_control: `make demo` and `make test` set everything up on a fresh machine, then run.
# Any Python 3 with the ROS 2 Jazzy wheels (3.11 here; a stock Jazzy machine has 3.12).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.requirements-installed
INSTALL := install/cd_control
PYTHONPATH_OUTER := $(PYTHONPATH)
# Loopback-only DDS, a domain of this run's own, ROS logs inside build/.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 100 + 1 )))
export ROS_DOMAIN_ID := $(ROS_DOMAIN_ID)
export ROS_LOG_DIR := $(CURDIR)/build/ros_log
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export OPENBLAS_NUM_THREADS ?= 1
export PATH := $(CURDIR)/$(INSTALL)/lib/cd_control:$(CURDIR)/$(VENV)/bin:$(PATH)
# colcon installs into lib/pythonX.Y of the interpreter it runs under: ask that interpreter.
PYV = $(shell $(if $(wildcard $(PY)),$(PY),$(PYTHON)) -c \
  'import sys; print("python%d.%d" % sys.version_info[:2])')
export PYTHONPATH = $(CURDIR)/$(INSTALL)/lib/$(PYV)/site-packages:$(PYTHONPATH_OUTER)


.PHONY: setup build demo test test-fast bench lint clean

setup: $(STAMP)

$(STAMP): requirements.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

# colcon builds the ament_python package as ROS users do; scripts land in lib/cd_control.
build: setup
	$(VENV)/bin/colcon --log-base build/colcon_log build --paths . \
	  --build-base build --install-base install --event-handlers console_cohesion- summary-

demo: build
	demo

# TESTS picks a subset: make test TESTS='test/test_model.py -x'. -rfEs: the summary names
# failures, errors and every skip with its reason (test_multihost's without root). WORKERS:
# pytest-xdist processes, one per core (each on its own ROS domain, test/conftest.py); 0 runs
# the tests in one process (make test WORKERS=0 TESTS='... -x --pdb').
TESTS ?= test
WORKERS ?= 2
PYTEST := $(PY) -m pytest -q -p no:cacheprovider -rfEs --durations=25 -n $(WORKERS)
test: build
	$(PYTEST) $(TESTS)

# The tests without the ros marker (the pure modules, no ROS context: test/conftest.py) and
# without the slow one (heavy syntheses and brute-force references, which make test runs).
test-fast: build
	$(PYTEST) -m 'not ros and not slow' $(TESTS)

bench: build
	$(PY) bench/run_all.py

lint: setup
	$(PY) -m pytest -q -p no:cacheprovider test/test_lint.py

clean:
	rm -rf build install log
