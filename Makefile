# VolFMaps developer commands. Every target creates the virtual environment it needs.
#   make demo      run the core on two generated shapes and print a report (main job)
#   make test      ruff + the whole test suite on Python 3.13 + bpy 5.3 (primary target) and on
#                  Python 3.11 + bpy 4.5 LTS + numpy < 2 (second target)
#   make bench     speed and memory benchmarks (tables on stdout, JSON in bench/results/)

SHELL := /bin/bash
PY313 = $(shell tools/find_python.sh 3.13)
PY311 = $(shell tools/find_python.sh 3.11)
VENV313 := .venv-313
VENV311 := .venv-311
PYTEST_FLAGS ?=
export BLENDER_USER_RESOURCES ?= $(CURDIR)/.blender-user
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: demo test test-313 test-311 bench lint clean

$(VENV313)/.stamp: requirements/py313.txt requirements/dev.txt
	$(PY313) -m venv $(VENV313)
	$(VENV313)/bin/python -m pip install -q --upgrade pip
	$(VENV313)/bin/python -m pip install -q -r requirements/py313.txt -r requirements/dev.txt
	touch $@

$(VENV311)/.stamp: requirements/py311.txt requirements/dev.txt
	$(PY311) -m venv $(VENV311)
	$(VENV311)/bin/python -m pip install -q --upgrade pip
	$(VENV311)/bin/python -m pip install -q -r requirements/py311.txt -r requirements/dev.txt
	touch $@

demo: $(VENV313)/.stamp
	$(VENV313)/bin/python -m core.demo

test: test-313 test-311

test-313: $(VENV313)/.stamp
	$(VENV313)/bin/ruff check .
	$(VENV313)/bin/python -m pytest $(PYTEST_FLAGS)

test-311: $(VENV311)/.stamp
	$(VENV311)/bin/python -m pytest $(PYTEST_FLAGS)

bench: $(VENV313)/.stamp
	$(VENV313)/bin/python bench/bench_spectrum.py
	$(VENV313)/bin/python bench/bench_tetrahedralize.py

lint: $(VENV313)/.stamp
	$(VENV313)/bin/ruff check .

clean:
	rm -rf $(VENV313) $(VENV311) .blender-user out dist
