# VolFMaps developer commands. Every target creates the virtual environment it needs.
#   make demo      the whole add-on workflow headless on Blender primitives -> out/ (main job)
#   make demo-core the core alone on two generated shapes, printing a short report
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

.PHONY: demo demo-core reproduce build test test-313 test-311 test-package bench lint clean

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
	$(VENV313)/bin/python tools/demo_blender.py --out out

demo-core: $(VENV313)/.stamp
	$(VENV313)/bin/python -m core.demo

test: test-313 test-311 test-package

test-313: $(VENV313)/.stamp
	$(VENV313)/bin/ruff check .
	$(VENV313)/bin/python -m pytest $(PYTEST_FLAGS)

test-311: $(VENV311)/.stamp
	$(VENV311)/bin/python -m pytest $(PYTEST_FLAGS)

# the extension zips (all platforms, both Blender Pythons) into dist/, validated by blender_ext.py
build: $(VENV313)/.stamp
	$(VENV313)/bin/python tools/build_extension.py --out dist

# install the linux zip into a bpy-only venv (no scipy/pytetwild) and run a match with it
VENVPKG := .venv-pkg
$(VENVPKG)/.stamp: requirements/py313.txt
	$(PY313) -m venv $(VENVPKG)
	$(VENVPKG)/bin/python -m pip install -q "$$(grep '^bpy==' requirements/py313.txt)"
	touch $@

test-package: $(VENV313)/.stamp $(VENVPKG)/.stamp
	$(VENV313)/bin/python tools/build_extension.py --platforms linux-x64 --variants 5.1 --out dist
	$(VENVPKG)/bin/python tools/check_package_install.py dist/volfmaps-0.1.0-blender5.1-linux_x64.zip

# the supplementary's experiments on ../shared/data -> reports/REPORT.md (plots, tables, timings)
reproduce: $(VENV313)/.stamp
	$(VENV313)/bin/python -m core.experiments all --out reports

bench: $(VENV313)/.stamp
	$(VENV313)/bin/python bench/bench_spectrum.py
	$(VENV313)/bin/python bench/bench_tetrahedralize.py
	$(VENV313)/bin/python bench/bench_match.py

lint: $(VENV313)/.stamp
	$(VENV313)/bin/ruff check .

clean:
	rm -rf $(VENV313) $(VENV311) $(VENVPKG) .blender-user out dist
