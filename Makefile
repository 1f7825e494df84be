# Top-level entry points. `make demo` and `make test` set up everything they
# need on a fresh machine: the virtual environment with pinned dependencies,
# and Debian packages (valgrind, clang, qemu-user, cross compilers) when missing.
SHELL := /bin/bash
PY_SYS ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stamp
SOLVER ?= uav_nav
TARGET ?= native
# Debian packages the tests use (installed when missing, as root)
DEB_PACKAGES ?= valgrind clang llvm libclang-rt-14-dev qemu-user gcc-aarch64-linux-gnu libc6-dev-arm64-cross

.PHONY: venv deps demo test test-fast build bench clean fuzz cross bundle bench-open test-open bench-problems

venv: $(STAMP)
$(STAMP): requirements.txt
	$(PY_SYS) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	touch $(STAMP)

# Debian packages: install only what is missing (needs root and apt-get).
deps:
	@missing=""; for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  if [ "$$(id -u)" = 0 ]; then apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; fi; \
	fi

build: venv
	$(PY) -m codegen build examples/uav_nav.py

demo: venv
	$(PY) -m codegen build examples/uav_nav.py
	$(PY) examples/solve_flagship.py generated/uav_nav
	$(PY) -m sim demo --out generated/report
	$(PY) -m sim demo --guide --out generated/report/guide u_trap pocket_field
	$(PY) -m sim beyond --out generated/report/beyond

test: venv deps
	$(PY) -m pytest -q tests

# One layer of the tests: make test-codegen|test-runtime|test-server|test-clients|test-sim|test-oracles|test-project
TEST_LAYERS := $(addprefix test-,codegen runtime server clients sim oracles project)
.PHONY: $(TEST_LAYERS)
$(TEST_LAYERS): test-%: venv deps
	$(PY) -m pytest -q tests/$*

bench: venv
	$(PY) bench/bench_solver.py
	$(PY) bench/bench_quality.py

# Problems beyond the flagship (OCPs from other tools' examples, Hock-Schittkowski) against IPOPT
# and alpaqa: bench/results/problems.md. alpaqa goes beside the benchmark (bench/.alpaqa), never
# into the environment; without it the benchmark runs without alpaqa. BENCH_ARGS="--cold 10" etc.
ALPAQA_DIR := bench/.alpaqa
bench-problems: venv
	@test -d $(ALPAQA_DIR)/alpaqa || $(PY) -m pip install -q --no-deps --target $(ALPAQA_DIR) \
	  -r bench/problems/requirements-alpaqa.txt || echo "alpaqa did not install: the benchmark runs without it"
	PYTHONPATH=$(ALPAQA_DIR) ALPAQA_CACHE_DIR=$(CURDIR)/$(ALPAQA_DIR)/cache $(PY) bench/bench_problems.py $(BENCH_ARGS)

# The flagship is regenerated first so that fuzz_flagship fuzzes the current code.
fuzz: venv deps
	$(PY) -m codegen build examples/uav_nav.py
	FLAGSHIP_DIR=generated/uav_nav bash fuzz/run.sh $${SECONDS_EACH:-60}

clean:
	rm -rf generated/*/ $(VENV)

# Cross-compile the generated solver's server and self-test (static) for a target:
#   make cross TARGET=atom-x5|aarch64|native SOLVER=uav_nav
generated/$(SOLVER)/manifest.json:
	$(MAKE) venv
	$(PY) -m codegen build examples/$(SOLVER).py

cross: venv deps generated/$(SOLVER)/manifest.json
	$(PY) -m codegen.cross build --target $(TARGET) --solver $(SOLVER)

bundle: venv deps generated/$(SOLVER)/manifest.json
	$(PY) -m codegen.cross bundle --target $(TARGET) --solver $(SOLVER)

# Side by side with OpEn (opengen from PyPI, Rust from crates.io; see bench/open/README.md).
# The OpEn build (~16 min on 2 cores) is reused when present; OPEN_REBUILD=1 forces it.
OPEN_BIN := bench/open_build/target/release
bench-open: venv
	$(PY) -m pip install -q -r bench/open/requirements.txt
	@if [ "$(OPEN_REBUILD)" = 1 ] || [ ! -x $(OPEN_BIN)/tcp_iface_uav_nav_open ] || [ ! -x $(OPEN_BIN)/open_driver ]; then \
	  $(PY) bench/open/build_open.py --python-bindings --jobs $${CARGO_BUILD_JOBS:-2}; fi
	@test -f bench/data/instances.npz || $(PY) bench/make_instances.py
	$(PY) bench/bench_open.py

test-open: venv
	$(PY) -m pip install -q -r bench/open/requirements.txt
	OPEN_TESTS=1 $(PY) -m pytest -q tests/oracles/test_open.py
