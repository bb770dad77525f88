# dpdata: `make demo` runs the main job on the sample data, `make test` runs every check.
# Both create the project venv (.venv) the tests and benchmarks use.

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(abspath $(VENV))/bin/python
export CARGO_TARGET_DIR ?= $(HOME)/.cache/dpdata-target
export DPDATA_PYTHON ?= $(PY)
BIN := $(CARGO_TARGET_DIR)/debug/dpdata
DEMO := demo-out

.PHONY: venv demo test bench clean

$(VENV)/.installed: requirements-dev.txt
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --upgrade pip
	$(VENV)/bin/pip install --quiet -r requirements-dev.txt
	touch $@

venv: $(VENV)/.installed

demo: venv
	cargo build --bin dpdata
	$(BIN) sample-data --out $(DEMO)/logs --overwrite
	$(BIN) inspect $(DEMO)/logs/episode_000000.mcap
	$(BIN) ingest $(DEMO)/logs --config presets/sample.toml --out $(DEMO)/dataset --overwrite
	$(BIN) inspect $(DEMO)/dataset

test: venv
	cargo fmt --all -- --check
	cargo clippy --workspace --all-targets -- -D warnings
	set -o pipefail; cargo test --workspace 2>&1 | tee $(CARGO_TARGET_DIR)/dpdata-test.log
	@awk '/^test result:/ { passed += $$4; failed += $$6 } END { printf "%d passed, %d failed\n", passed, failed }' \
		$(CARGO_TARGET_DIR)/dpdata-test.log

bench: venv
	cargo build --release --bin dpdata
	$(PY) bench/pusht_ingest.py --dpdata $(CARGO_TARGET_DIR)/release/dpdata
	$(PY) bench/mcap_ingest.py --dpdata $(CARGO_TARGET_DIR)/release/dpdata
	$(PY) bench/bag_ingest.py --dpdata $(CARGO_TARGET_DIR)/release/dpdata

clean:
	rm -rf $(DEMO)
