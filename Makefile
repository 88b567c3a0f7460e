# The README's set-up: `make demo` runs the main job, `make test` the tests.
# Each target creates or updates the virtual environment on its own.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out

.PHONY: demo test bench setup system-deps browser

demo: setup
	$(BIN)/undercloth demo --out $(OUT)/demo

test: setup browser
	$(BIN)/python -m pytest -q tests

bench: setup
	$(BIN)/undercloth benchmark --quick --out $(OUT)/benchmark

setup: system-deps $(VENV)/.installed

system-deps:
	@missing=""; \
	{ ldconfig -p 2>/dev/null || /sbin/ldconfig -p; } | grep -q 'libusb-1.0.so.0' || missing=" libusb-1.0-0"; \
	$(PYTHON) -c 'import ensurepip, venv' 2>/dev/null || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing system packages:$$missing"; \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q$$missing; \
	  else \
	    echo "undercloth needs the Debian packages:$$missing. Run: sudo apt-get install -y$$missing" >&2; exit 1; \
	  fi; \
	fi

# The test of report.html opens it in headless Chromium (Debian's package).
browser:
	@if ! command -v chromium >/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing system packages: chromium"; \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium; \
	  else \
	    echo "the browser test of report.html needs Debian's chromium and is skipped without it. Run: sudo apt-get install -y chromium" >&2; \
	  fi; \
	fi

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@
