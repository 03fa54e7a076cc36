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

# Debian packages: libusb-1.0-0 (open3d needs it to import), libgomp1 (open3d), iproute2 (the
# multi-host tests' network namespaces), openssl (their TLS certificates). Installed when running
# as root; otherwise the command to run is printed.
DEB_PKGS := libusb-1.0-0 libgomp1 iproute2 openssl
system-deps:
	@missing=""; for p in $(DEB_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing) >/dev/null; \
	else echo "missing Debian packages:$$missing — run: sudo apt-get install$$missing" >&2; exit 1; fi

$(STAMP): pyproject.toml common/pyproject.toml edge/pyproject.toml planner/pyproject.toml arm_bridge/pyproject.toml
	$(MAKE) system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e ./common[foxglove] -e ./edge[sim] -e ./planner[viz,open3d] -e ./arm_bridge -e .[dev]
	@# Compile the planner's and the arm bridge's kernels into their disk caches now, not in the
	@# first node's first plan or query.
	$(BIN)/python -c "from plantnbv.planner import kernels; kernels.warm()"
	$(BIN)/python -c "from plantnbv.arm_bridge.model import WamModel; from plantnbv.arm_bridge.planning import warm_kernels; warm_kernels(WamModel())"
	touch $(STAMP)

bench: $(STAMP)
	$(BIN)/python bench/run_all.py

eval: $(STAMP)
	$(BIN)/plantnbv eval

# Lint: ruff (pinned in pyproject.toml) and mypy (config in pyproject.toml: strict on the cores).
lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check . && $(BIN)/python -m mypy

clean:
	rm -rf $(VENV) plantnbv-demo
