# savn: the two commands of the README are `make run` (set up + main job) and `make test`.
# Everything installs into .venv; wheels are kept in a wheelhouse under ~/.cache/savn so a second
# setup (or a CI run on the same machine) does not download torch again.

VENV      ?= .venv
PY        := $(VENV)/bin/python
WHEELS    ?= $(HOME)/.cache/savn/wheels
DEPS_STAMP := $(VENV)/.deps-stamp
BUILD_STAMP := $(VENV)/.build-stamp
LINT_STAMP := $(VENV)/.lint-stamp
RUST_SRC  := $(shell find crates -name '*.rs' -o -name Cargo.toml) Cargo.toml Cargo.lock pyproject.toml
export VIRTUAL_ENV := $(abspath $(VENV))

.PHONY: help setup run test lint fmt rust-test py-test bench mutants clean

help: ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | sed -E 's/:.*## /\t/' | expand -t 12

setup: $(BUILD_STAMP) ## .venv with every dependency and the Rust core built (release)

$(DEPS_STAMP): pyproject.toml scripts/deps.py
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) scripts/deps.py dev > $(VENV)/requirements.txt
	echo "maturin>=1.9,<2" >> $(VENV)/requirements.txt
	mkdir -p $(WHEELS)
	$(PY) -m pip download -q -d $(WHEELS) -r $(VENV)/requirements.txt
	$(PY) -m pip install -q --find-links $(WHEELS) -r $(VENV)/requirements.txt
	touch $@

$(BUILD_STAMP): $(DEPS_STAMP) $(RUST_SRC)
	$(VENV)/bin/maturin develop --release -q
	touch $@

# The main job on embedded defaults (synthetic sound bank, procedural scenes; no download):
# train avnav-label for a few minutes, then evaluate it and random-with-perfect-stop on the
# same val episodes. Each `make run` starts a fresh run in runs/quickstart/train.
run: setup ## set up, train avnav-label briefly and evaluate it (quickstart)
	rm -rf runs/quickstart/train
	$(VENV)/bin/savn train --config configs/quickstart.yaml --run-dir runs/quickstart/train
	$(VENV)/bin/savn eval --checkpoint runs/quickstart/train --split val
	$(VENV)/bin/savn eval --config configs/quickstart.yaml --agent random-perfect-stop --split val

# Lint needs only ruff (and cargo): no torch, no build of the extension.
$(LINT_STAMP): pyproject.toml scripts/deps.py
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) scripts/deps.py --only ruff > $(VENV)/lint-requirements.txt
	mkdir -p $(WHEELS)
	$(PY) -m pip install -q --find-links $(WHEELS) -r $(VENV)/lint-requirements.txt
	touch $@

lint: $(LINT_STAMP) ## cargo fmt --check, clippy -D warnings, ruff check, ruff format --check
	cargo fmt --all -- --check
	cargo clippy --all-targets --all-features -- -D warnings
	$(VENV)/bin/ruff check python tests scripts
	$(VENV)/bin/ruff format --check python tests scripts

fmt: $(LINT_STAMP) ## format Rust and Python in place
	cargo fmt --all
	$(VENV)/bin/ruff format python tests scripts

rust-test: ## cargo test
	cargo test --workspace

py-test: setup ## pytest (after building the extension)
	$(VENV)/bin/python -m pytest tests

# All tests: lint, Rust, Python. pytest exits 5 when it collects nothing, which fails here too.
test: lint rust-test py-test ## everything CI runs: lint, rust-test, py-test

# Hand-made mutation testing of the learning code (docs/testing.md): each mutant applied to a
# temporary copy of python/savn, tests/test_algorithms.py run against it. About 35 x 10-60 s;
# not part of `make test`.
mutants: setup ## mutation testing of PPO, GAE and the extractor path (slow; docs/testing.md)
	$(VENV)/bin/python scripts/mutants.py --json mutants.json

bench: setup ## savn bench nav
	$(VENV)/bin/savn bench nav

clean: ## remove .venv, target and runs
	rm -rf $(VENV) target runs
