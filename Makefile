# Two commands on a fresh machine: `make demo` runs the program, `make test` runs the tests.
# Each creates .venv and installs what it needs the first time.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
INSTALLER_STAMP := $(VENV)/.installer-stamp

.PHONY: demo test lint bench bench-peers screenshots installer clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,fast]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/fieldcal demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	for b in bench/bench_*.py; do QT_QPA_PLATFORM=offscreen $(BIN)/python $$b || exit 1; done

# FieldCal against bitcraze cflib (bench/bench_peers.py) in a venv of its own, .venv-bench:
# cflib pins numpy ~2.2 and scipy ~1.14, so it never enters the program's venv (editable:
# the benchmark runs this checkout's code).
BENCH_VENV := .venv-bench
BENCH_STAMP := $(BENCH_VENV)/.installed-stamp

$(BENCH_STAMP): pyproject.toml
	$(PYTHON) -m venv $(BENCH_VENV)
	$(BENCH_VENV)/bin/python -m pip install --quiet --upgrade pip
	$(BENCH_VENV)/bin/python -m pip install --quiet -e '.[bench]'
	touch $(BENCH_STAMP)

bench-peers: $(BENCH_STAMP)
	QT_QPA_PLATFORM=offscreen $(BENCH_VENV)/bin/python -m bench.bench_peers

# The GUI tests again, saving what they render to docs/screenshots/ (1366 × 768).
screenshots: $(STAMP)
	FIELDCAL_SCREENSHOTS=1 QT_QPA_PLATFORM=offscreen $(BIN)/python -m pytest -q tests/app
	$(BIN)/python docs/screenshots/report_pages.py  # needs pdftoppm (poppler-utils)

# PyInstaller (the `installer` extra) only for this target, never for the program itself.
$(INSTALLER_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[test,fast,installer]'
	touch $(INSTALLER_STAMP)

# The frozen one-folder build in dist/fieldcal/, its .tar.gz and the .deb (installer/README.md).
installer: $(INSTALLER_STAMP)
	$(BIN)/python installer/build.py

clean:
	rm -rf $(VENV) $(BENCH_VENV) build dist *.egg-info
