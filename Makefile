# Quick start on a machine without ROS: `make demo`, `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BENCH_STAMP := $(VENV)/.bench-installed

.PHONY: venv demo psf-cases test multihost lint docs bench bench-fresh clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt requirements-ros.txt setup.py package.xml
	$(PYTHON) -m venv $(VENV)
	touch $(VENV)/COLCON_IGNORE
	$(PY) -m pip install --quiet -r requirements-ros.txt -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

## Seeds 000 and 001 through the node graphs on simulated time: tables + out/*.png, and one
## field pass at 200 l/ha per controller and sprayer (out/field_pass/: as-applied CSV, GeoJSON, dose maps);
## rosbag2 bag (MCAP) per loop: out/flow_demo_bag, out/boom_demo_bag (docs/recording.md);
## the seed rig commissioned from a simulated excitation test: out/flow_commissioned.yaml;
## the demo field through field_sim.launch.py's node graph (field_24m, sections automatic).
## Faults (kind@start-end[:value], see sprayer_sim/faults.py), e.g.
## make demo FLOW_FAULTS='stale@20-25' BOOM_SENSOR_FAULTS='dropout@3-3.5'
FLOW_FAULTS ?=
BOOM_PLANT_FAULTS ?=
BOOM_SENSOR_FAULTS ?=
demo: $(STAMP)
	$(PY) -m sprayer_sim.demos.flow_demo --out out/flow_demo.png --bag out/flow_demo_bag \
		$(if $(FLOW_FAULTS),--faults $(FLOW_FAULTS))
	$(PY) -m sprayer_sim.demos.boom_demo --out out/boom_demo.png --bag out/boom_demo_bag \
		$(if $(BOOM_PLANT_FAULTS),--plant-faults $(BOOM_PLANT_FAULTS)) \
		$(if $(BOOM_SENSOR_FAULTS),--sensor-faults $(BOOM_SENSOR_FAULTS))
	$(PY) -m sprayer_sim.demos.field_pass --table --out out/field_pass
	$(PY) -m sprayer_sim.demos.excitation_demo --plant seed_rig --out out/excitation.csv
	$(PY) -m sprayer_control.cli.commission out/excitation.csv --out out/flow_commissioned.yaml
	$(PY) -m sprayer_sim.demos.valve_sweep_demo --plant seed_rig --out out/valve_sweep.csv
	$(PY) -m sprayer_control.cli.valve_sweep out/valve_sweep.csv --out out/valve_commissioned.yaml
	$(PY) -m sprayer_sim.demos.field_pass --params out/valve_commissioned.yaml
	$(PY) -m sprayer_sim.demos.field_graph --sprayer field_24m

## Seed 002's case studies (PSF with anti-windup vs the GPC): tables + out/psf_cases.png
psf-cases: $(STAMP)
	$(PY) -m sprayer_sim.demos.psf_cases --plot out/psf_cases.png

## Two pytest-xdist workers, a test file each at a time, each worker's DDS graphs and node
## processes on domain ids of its own (tests/conftest.py); PYTEST_ARGS= runs it in one.
## Bytecode is cached even where PYTHONDONTWRITEBYTECODE is set: without it each worker
## compiles, and rewrites the asserts of, every test module on every run (collecting tests/
## took 10.6 s, 3.1 s with the cache), and every node process it starts compiles the package.
PYTEST_ARGS ?= -n 2 --dist loadfile
test: $(STAMP)
	PYTHONDONTWRITEBYTECODE= $(PY) -m pytest -q $(PYTEST_ARGS) tests

## The nodes on separate hosts: network namespaces on a bridge, one cable pulled (about 2 min,
## docs/multihost.md; figures in out/multihost.json). Needs root and iproute2; otherwise every
## test is skipped with the reason and the target still succeeds. Not part of `make test`.
multihost: $(STAMP)
	$(PY) -m pytest -q -rs tests_multihost

lint: $(STAMP)
	$(PY) -m flake8 sprayer_control sprayer_sim msg_defs tools tests tests_multihost bench \
		launch setup.py

## Benchmark-only peers (QP solvers, psutil): never runtime dependencies.
$(BENCH_STAMP): requirements-bench.txt $(STAMP)
	$(PY) -m pip install --quiet -r requirements-bench.txt
	touch $(BENCH_STAMP)

## Issue 6's figures against their peers, measured in the same run; exits 1 on a missed goal.
## Each section first waits (up to 120 s) for the rest of the machine to be quiet and then
## reports how busy it was. BENCH_ARGS, e.g. "--only qp,explicit"; figures in out/bench.json.
BENCH_ARGS ?= --wait-quiet 120
bench: $(BENCH_STAMP)
	$(PY) -m bench $(BENCH_ARGS)

## The test suite's wall time, and `make test` in a fresh clone of HEAD (about 3 min).
bench-fresh: $(BENCH_STAMP)
	$(PY) -m bench --only suite --fresh-clone --wait-quiet 120 --json out/bench-fresh.json

## Regenerate the README's executables / topics / parameters tables and the Foxglove layout.
docs: $(STAMP)
	$(PY) -m tools.reference_docs --write
	$(PY) -m sprayer_sim.harness.foxglove --write

clean:
	rm -rf $(VENV) out build install log *.egg-info
