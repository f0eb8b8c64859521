# DSDM ROS 2 workspace. The two commands a newcomer needs:
#   make demo   - set up (if needed) and run the main job
#   make test   - set up (if needed) and run the test suite
# Setup is idempotent: a pinned venv in .venv/, the wheels' CMake fix, colcon build into install/.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := help

# Every run gets its own DDS domain (override: make test DOMAIN=42) and stays on loopback.
DOMAIN ?= $(shell echo $$(( ($$$$ % 80) + 11 )))
RUN_ENV = . .setup/env.sh && export ROS_DOMAIN_ID=$(DOMAIN) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
PYTEST_ARGS ?=
BENCH_ARGS ?=
TESTS ?= test
REALTIME ?= 0

.PHONY: help setup build test demo bench clean

help:
	@echo "make demo    run the main job (sets up the workspace first)"
	@echo "make test    run the tests (sets up the workspace first)"
	@echo "make bench   run the benchmarks"
	@echo "make setup   only set up: .venv (pinned wheels), CMake fix, colcon build"
	@echo "make clean   remove build/, install/, log/ (keeps .venv)"

setup build:
	@bash .setup/setup.sh

test: setup
	@$(RUN_ENV) && echo "[test] ROS_DOMAIN_ID=$$ROS_DOMAIN_ID" && rc=0 && \
	  { python -m pytest $(TESTS) $(PYTEST_ARGS) || rc=$$?; } && \
	  if [ $$rc -eq 5 ]; then echo "[test] pytest collected no tests (exit 5)"; rc=0; fi && exit $$rc

demo: setup
	@$(RUN_ENV) && python -m dsdm_sim_node.demo $(if $(filter 1,$(REALTIME)),--realtime,)

bench: setup
	@$(RUN_ENV) && cd test && python -m bench --out $(CURDIR)/runs/bench $(BENCH_ARGS)

clean:
	rm -rf build install log
