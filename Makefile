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
SCENARIO ?=

.PHONY: help setup build test demo bench bench-session calibrate calibrate-check calibrate-sensitivity clean

help:
	@echo "make demo           run the main job (sets up the workspace first)"
	@echo "make test           run the tests (sets up the workspace first)"
	@echo "make bench          run the benchmarks (runs/bench/results.json)"
	@echo "make bench-session  the realtime pair for 10 min on a busy machine (runs/bench_session)"
	@echo "make calibrate      import the prototype's logs, identify config/dsdm_prototype_hw.yaml"
	@echo "make calibrate-check  leave-one-out: each log validated on a profile identified without it"
	@echo "make calibrate-sensitivity  each log validated under 9 small variations (lead, i1 +-5 %)"
	@echo "make setup          only set up: .venv (pinned wheels), CMake fix, colcon build"
	@echo "make clean          remove build/, install/, log/ (keeps .venv)"
	@echo ""
	@echo "variables (make demo REALTIME=1 SCENARIO=stiff_object, make test TESTS=test/test_plant.py):"
	@echo "  DOMAIN=N       ROS_DOMAIN_ID of the run (default: one of 11-90 picked from the PID)"
	@echo "  REALTIME=1     demo at 1 kHz wall clock (realtime sim + driver) instead of lockstep"
	@echo "  SCENARIO=NAME  demo: only this scenario (a name of config/scenarios, spec_table, or a"
	@echo "                 scenario file's path); several: SCENARIO=\"stiff_object fixed_ground\""
	@echo "  TESTS=PATHS    test: only these test files or node ids (default: test)"
	@echo "  PYTEST_ARGS=.. test: more pytest options, e.g. PYTEST_ARGS=\"-q -k watchdog\""
	@echo "  BENCH_ARGS=..  bench: e.g. BENCH_ARGS=--quick; bench-session: e.g. \"--minutes 2\""

setup build:
	@bash .setup/setup.sh

test: setup
	@$(RUN_ENV) && echo "[test] ROS_DOMAIN_ID=$$ROS_DOMAIN_ID" && rc=0 && \
	  { python -m pytest $(TESTS) $(PYTEST_ARGS) || rc=$$?; } && \
	  if [ $$rc -eq 5 ]; then echo "[test] pytest collected no tests (exit 5)"; rc=0; fi && exit $$rc

demo: setup
	@$(RUN_ENV) && python -m dsdm_sim_node.demo $(if $(filter 1,$(REALTIME)),--realtime,) \
	  $(if $(strip $(SCENARIO)),--only $(SCENARIO),)

bench: setup
	@$(RUN_ENV) && cd test && python -m bench --out $(CURDIR)/runs/bench $(BENCH_ARGS)

bench-session: setup
	@$(RUN_ENV) && cd test && python -m bench.session --out $(CURDIR)/runs/bench_session $(BENCH_ARGS)

# The calibrated profile from the prototype's logs (../shared/hardware_logs or LOGS=DIR): each
# log imported as a bag, then identify's mode-wise regression; the --set values are facts of
# the hardware, not fitted (ratio 23.2, kt of the importer, the drives' 8 A, the brake that
# holds M2 at 8 A: (R2/R1)*8 A*kt2 = 3.8 N*m at M1).
LOGS ?= ../shared/hardware_logs
CALIBRATION_SETS = --set plant.r1=23.2 --set plant.m1_torque_constant=0.0302 \
  --set plant.m2_torque_constant=0.0234 --set plant.m1_current_limit=8.0 \
  --set plant.m2_current_limit=8.0 --set plant.m1_stall_torque=0.2416 \
  --set plant.m2_stall_torque=0.1872 --set plant.m1_no_load_speed=2000.0 \
  --set plant.m2_no_load_speed=5000.0 --set plant.brake_holding_torque=5.0 \
  --set plant.brake_slip_torque=4.0 --set driver.m1_torque_limit=0.2416 \
  --set driver.m2_torque_limit=0.1872
calibrate: setup
	@$(RUN_ENV) && rm -rf runs/calibration && mkdir -p runs/calibration && \
	  for f in $(LOGS)/*.npy; do \
	    install/dsdm_sim_node/lib/dsdm_sim_node/import_log "$$f" \
	      -o runs/calibration/$$(basename "$$f" .npy) > /dev/null || exit 1; done && \
	  install/dsdm_sim_node/lib/dsdm_sim_node/identify runs/calibration/* \
	    -o config/dsdm_prototype_hw.yaml --base config/dsdm_prototype.yaml \
	    --velocity-filter report $(CALIBRATION_SETS) --json runs/calibration/identify.json

# Leave-one-out check of that calibration (dsdm_sim_node/crossvalidate.py): each log validated
# with the authors' law on a profile identified, as above, from the other logs
calibrate-check: setup
	@$(RUN_ENV) && mkdir -p runs && \
	  install/dsdm_sim_node/lib/dsdm_sim_node/crossvalidate $(LOGS)/*.npy \
	    --base config/dsdm_prototype.yaml $(CALIBRATION_SETS) --out runs/crossvalidate \
	    --json runs/crossvalidate/crossvalidate.json

calibrate-sensitivity: setup
	@$(RUN_ENV) && mkdir -p runs/sensitivity && \
	  install/dsdm_sim_node/lib/dsdm_sim_node/sensitivity $(LOGS)/*.npy \
	    --params config/dsdm_prototype_hw.yaml --json runs/sensitivity/sensitivity.json

clean:
	rm -rf build install log
