# Top-level entry points. `make demo` and `make test` set up everything they need.
SHELL := /bin/bash
PY_SYS ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp

.PHONY: venv demo test build clean

venv: $(STAMP)
$(STAMP): requirements.txt
	$(PY_SYS) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	touch $(STAMP)

build: venv
	$(PY) -m codegen build examples/uav_nav.py

clean:
	rm -rf generated/*/ $(VENV)
