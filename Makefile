# plantnbv — one-command setup, demo and tests on a fresh Debian machine with Python 3.11.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test dev system-deps bench eval lint clean

# The whole pipeline on loopback: simulated camera and WAM, separate processes.
demo: $(STAMP)
	$(BIN)/plantnbv demo --out plantnbv-demo

# The whole test suite.
test: $(STAMP)
	$(BIN)/python -m pytest

dev: $(STAMP)

# open3d needs libusb-1.0 to import; installed when running as root, otherwise explained.
system-deps:
	@if $(PYTHON) -c "import ctypes.util,sys; sys.exit(0 if ctypes.util.find_library('usb-1.0') else 1)"; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 libgomp1 iproute2 openssl) >/dev/null; \
	else echo "open3d needs libusb-1.0: run 'sudo apt-get install libusb-1.0-0' and retry" >&2; exit 1; fi

$(STAMP): pyproject.toml common/pyproject.toml edge/pyproject.toml planner/pyproject.toml arm_bridge/pyproject.toml
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ./common[foxglove] -e ./edge[sim] -e ./planner[viz,open3d] -e ./arm_bridge -e .[dev]
	touch $(STAMP)

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

eval: $(STAMP)
	$(BIN)/plantnbv eval

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) plantnbv-demo
