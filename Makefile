# GeoRay for QGIS — one command for the main job (make demo), one for the tests (make test).
# Each sets up what it needs on a fresh Debian 12 machine: apt packages (QGIS, PROJ grids),
# then the backend virtual environment in .venv (torch CPU build, rasterio, pyproj, ...).

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
SYSPY  := /usr/bin/python3
STAMP  := $(VENV)/.georay-installed
QGIS_ENV := QT_QPA_PLATFORM=offscreen QGIS_PLUGINPATH=$(CURDIR) PYTHONPATH=$(CURDIR)
DEMO_DIR ?= demo-output

.PHONY: setup system venv test test-backend test-qgis demo demo-pleiades geometry-demo plugin bench lint clean

setup: system venv

system:
	@bash scripts/ensure_system.sh

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q torch==2.13.0
	$(VPY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

test: setup
	$(VPY) -m pytest -q tests/backend
	$(QGIS_ENV) GEORAY_BACKEND_PYTHON=$(CURDIR)/$(VPY) $(SYSPY) -m pytest -q -p no:cacheprovider tests/qgis

test-backend: venv
	$(VPY) -m pytest -q tests/backend

test-qgis: setup
	$(QGIS_ENV) GEORAY_BACKEND_PYTHON=$(CURDIR)/$(VPY) $(SYSPY) -m pytest -q -p no:cacheprovider tests/qgis

demo: setup
	$(VPY) scripts/demo.py --out $(DEMO_DIR)

demo-pleiades: setup
	$(VPY) scripts/demo.py --out $(DEMO_DIR) --pleiades

geometry-demo: setup
	$(VPY) -m georay geometry --images ../shared/data/pleiades-reunion-pair/img_01.tif ../shared/data/pleiades-reunion-pair/img_02.tif --progress bar

plugin:
	$(SYSPY) scripts/build_plugin_zip.py

bench: venv
	$(VPY) benchmarks/rpc_throughput.py

lint: venv
	$(VPY) -m ruff check backend georay_qgis tests benchmarks scripts

clean:
	rm -rf $(DEMO_DIR) build dist *.egg-info backend/*.egg-info
