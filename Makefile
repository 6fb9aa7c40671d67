# posekit: `make demo` and `make test` each do the whole set-up on a fresh Debian machine.
# The venv gets the exact versions of requirements.lock (what CI tested); `make lock` refreshes it on purpose.
# Re-running is fast: the venv is reinstalled only when the lock or the packaging files change.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
LOCK := requirements.lock
STAMP := $(VENV)/.posekit-installed
DEPS := $(LOCK) pyproject.toml setup.py Makefile scripts/setup-system.sh
PIP := $(BIN)/python -m pip --disable-pip-version-check
# The lock pins torch==2.13.0+cpu: this machine's local CPU wheel (elsewhere: PyTorch's CPU index, see README).
WHEELS := $(if $(wildcard /opt/wheels/*.whl),--find-links /opt/wheels)

.PHONY: setup lock test lint demo figures bench clean

setup: $(STAMP)

$(STAMP): $(DEPS)
	@bash scripts/setup-system.sh
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q $(WHEELS) -r $(LOCK)
	$(PIP) install -q --no-deps --no-build-isolation -e .
	@touch $(STAMP)

# Re-resolve every direct and transitive dependency from pyproject.toml's ranges into requirements.lock.
lock: $(STAMP)
	$(BIN)/pip-compile -q --extra dev --extra learn --extra ray --strip-extras --allow-unsafe $(WHEELS) \
		--no-emit-find-links --no-emit-index-url --output-file $(LOCK) pyproject.toml
	@echo "wrote $(LOCK); review the diff, then run make test"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

test: lint
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/posekit demo --out demo-out

bench: $(STAMP)
	for f in benchmarks/bench_*.py; do echo "== $$f"; $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) build *.egg-info demo-out
