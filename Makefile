# Quick start on a machine without ROS: `make demo`, `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv test lint clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt requirements-ros.txt setup.py package.xml
	$(PYTHON) -m venv $(VENV)
	touch $(VENV)/COLCON_IGNORE
	$(PY) -m pip install --quiet -r requirements-ros.txt -r requirements-dev.txt
	$(PY) -m pip install --quiet --no-deps -e .
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q tests

lint: $(STAMP)
	$(PY) -m flake8 sprayer_control sprayer_sim tests setup.py

clean:
	rm -rf $(VENV) out build install log *.egg-info
