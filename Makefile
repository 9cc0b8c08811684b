# hidem: the two commands a new user needs are `make demo` and `make test`.
# Each does its own set-up: gfortran (apt-get, when root), a virtual environment in .venv,
# and a build + install of hidem into it with meson-python.

PYTHON ?= python3
VENV   := .venv
VPY    := $(VENV)/bin/python
STAMP  := $(VENV)/.hidem-installed
SOURCES := $(shell find fortran hidem -type f \( -name '*.f90' -o -name '*.py' -o -name 'meson.build' \) 2>/dev/null) meson.build meson.options pyproject.toml
PIP_DEPS := numpy h5py matplotlib tqdm pytest hypothesis psutil meshio meson-python meson ninja
# the live view (hidem[view]) and its browser test's driver
VIEW_DEPS := viser selenium

.PHONY: demo test test-all bench gfortran venv-module paraview chromium install clean help \
	openmpi mpi

help:
	@echo "make demo      run the lottery drum, outputs under out/lottery/"
	@echo "make test      run the test suite (fast cases)"
	@echo "make test-all  run every test, slow ones included (installs paraview + xvfb when root)"
	@echo "make bench     print Cundall numbers (bench/cundall.py)"

gfortran:
	@if ! command -v gfortran >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "== installing gfortran with apt-get"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gfortran; \
	  else \
	    echo "error: gfortran is missing. Install it first (Debian/Ubuntu: sudo apt-get install gfortran;"; \
	    echo "       Fedora: sudo dnf install gcc-gfortran; macOS: brew install gcc), then run make again."; \
	    exit 1; \
	  fi; \
	fi

# Debian's python3 has no venv module without python3-venv: installed like gfortran
venv-module:
	@if ! $(PYTHON) -c "import ensurepip, venv" >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "== installing python3-venv with apt-get"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv; \
	  else \
	    echo "error: $(PYTHON) cannot create a virtual environment (no venv/ensurepip)."; \
	    echo "       Debian/Ubuntu: sudo apt-get install python3-venv; then run make again."; \
	    exit 1; \
	  fi; \
	fi

# ParaView (pvpython) and Xvfb for the slow test that opens the output with ParaView's
# readers; when they cannot be installed that test skips and says why
paraview:
	@if ! command -v pvpython >/dev/null 2>&1 || ! command -v xvfb-run >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "== installing paraview and xvfb with apt-get (for make test-all)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq paraview xvfb \
	      || echo "warning: paraview/xvfb not installed: the ParaView test will skip"; \
	  else \
	    echo "note: pvpython/xvfb-run missing (Debian: sudo apt-get install paraview xvfb): the ParaView test will skip"; \
	  fi; \
	fi

# Chromium and its driver (Debian's, the same build) for the live view's browser test
# (tests/test_view_browser.py); when they cannot be installed that test skips and says why
chromium:
	@if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "== installing chromium and chromium-driver with apt-get (the view's browser test)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver \
	      || echo "warning: chromium not installed: the browser test will skip"; \
	  else \
	    echo "note: chromium/chromedriver missing (Debian: sudo apt-get install chromium chromium-driver): the browser test will skip"; \
	  fi; \
	fi

# Open MPI (Debian's libopenmpi-dev, openmpi-bin) for the MPI build of the program that
# tests/test_mpi.py runs under mpirun; when it cannot be installed those tests skip and say why
openmpi:
	@if ! command -v mpifort >/dev/null 2>&1 || ! command -v mpirun >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "== installing libopenmpi-dev and openmpi-bin with apt-get (the MPI tests)"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libopenmpi-dev openmpi-bin \
	      || echo "warning: Open MPI not installed: the MPI tests will skip"; \
	  else \
	    echo "note: mpifort/mpirun missing (Debian: sudo apt-get install libopenmpi-dev openmpi-bin): the MPI tests will skip"; \
	  fi; \
	fi

# The MPI variant (meson -Dmpi=enabled) in its own build folder, for the MPI tests only:
# the installed package stays the build without MPI
MPI_BUILD := build-mpi
mpi: install openmpi
	@if command -v mpifort >/dev/null 2>&1; then \
	  if [ ! -f $(MPI_BUILD)/build.ninja ]; then \
	    PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/meson setup $(MPI_BUILD) -Dmpi=enabled; \
	  fi; \
	  PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VENV)/bin/ninja -C $(MPI_BUILD) hidem-run; \
	  $(VPY) -c "import mpi4py" 2>/dev/null || $(VPY) -m pip install -q mpi4py \
	    || echo "warning: mpi4py not installed: its test will skip"; \
	fi

$(VPY): | venv-module
	$(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip

$(STAMP): $(VPY) $(SOURCES) | gfortran
	$(VPY) -m pip install -q $(PIP_DEPS) $(VIEW_DEPS)
	PATH="$(CURDIR)/$(VENV)/bin:$$PATH" $(VPY) -m pip install -q --no-build-isolation --no-deps .
	@touch $(STAMP)

install: gfortran $(STAMP)

demo: install
	$(VPY) examples/lottery_drum.py --out out/lottery

test: install chromium mpi
	cd tests && ../$(VPY) -m pytest -q -ra

test-all: install paraview chromium mpi
	cd tests && ../$(VPY) -m pytest -q -ra -m "slow or not slow"

bench: install
	@echo "== bench/cundall.py --n 10000: its first run settles a dense packing into the cache"
	@echo "   bench/results/ (several minutes, progress below); later runs reuse it"
	$(VPY) bench/cundall.py --n 10000

clean:
	rm -rf build builddir $(MPI_BUILD) out $(STAMP)
