# itdnet: `make run` runs the main job, `make test` passes the tests. Both set up what
# they need on a fresh Debian machine: system packages, the Python environment, the build.

SHELL := /bin/bash
VENV := .venv
PYTHON := $(VENV)/bin/python
SYSTEM_PACKAGES := cmake g++ make libopenblas-dev liblapack-dev pkg-config
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SCAN := ../shared/data/kitti/sequences/00/velodyne/000000.bin

.PHONY: run test lint system venv build fixtures bench clean

run: build
	@mkdir -p out
	./target/release/itdnet project $(SCAN) --out out/range_image.png
	@echo "range image of the real KITTI scan $(SCAN): out/range_image.png"

test: lint
	cargo test
	cd training && ../$(PYTHON) -m pytest -q

lint: system venv
	cargo fmt --check
	cargo clippy --all-targets -- -D warnings
	$(VENV)/bin/ruff check training scripts
	$(VENV)/bin/ruff format --check training scripts

# Installs only what is missing; apt-get update runs only then.
system:
	@command -v cargo >/dev/null || { echo "cargo not found: install the Rust toolchain (rustup) first"; exit 1; }
	@missing=$$(for p in $(SYSTEM_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	python3 -c 'import ensurepip, venv' 2>/dev/null || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
		echo "installing:$$missing"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

venv: system $(VENV)/.installed

$(VENV)/.installed: training/requirements.txt
	test -x $(PYTHON) || python3 -m venv $(VENV)
	$(PYTHON) -m pip install -q --disable-pip-version-check -r training/requirements.txt
	touch $@

build: system venv
	cargo build --release

# Golden projection fixtures of the real scans (docs/projection.md); only when the spec changes.
fixtures: build
	for scan in ../shared/data/kitti/sequences/*/velodyne/*.bin; do \
		seq=$$(basename $$(dirname $$(dirname $$scan))); frame=$$(basename $$scan .bin); \
		./target/release/itdnet project $$scan --out tests/fixtures/projection/$${seq}_$${frame}_hdl64.npy; \
	done

bench: build
	cargo bench --bench lidar
	cargo bench --bench map

clean:
	cargo clean
	rm -rf $(VENV) out
