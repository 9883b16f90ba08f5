# itdnet: `make run` starts the service, `make test` passes the tests. Both set up what
# they need on a fresh Debian machine: system packages, the Python environment, the build.

SHELL := /bin/bash
VENV := .venv
PYTHON := $(VENV)/bin/python
# chromium: web/tests drive the operator page and the API reference in it, headless.
SYSTEM_PACKAGES := cmake g++ make libopenblas-dev liblapack-dev pkg-config chromium curl
# make image only: the container engine and the base image's bootstrap (scripts/image.sh).
IMAGE_PACKAGES := podman runc debootstrap
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SCAN := ../shared/data/kitti/sequences/00/velodyne/000000.bin
# The service (docs/service.md): the shipped graphs, a data folder, and the synthetic twin
# of KITTI 07 (every 5th frame) that the first start builds the default map `kitti-07` from.
MODELS ?= onnx
DATA ?= out/serve
TWIN ?= out/twin
ADDR ?= 127.0.0.1:8080
QUERY_SCAN := ../shared/data/kitti/sequences/07/velodyne/000000.bin
# The demo query: a scan the default map holds (the twin's frame 100 of 07, KITTI's 500),
# under moderate fog.
FOG_SCAN := $(TWIN)/fog-07-000100.bin
# Touched once every scan of the twin is written: an interrupted render is done again.
TWIN_RENDERED := $(TWIN)/.rendered
ITDNET := ./target/release/itdnet

.PHONY: run test lint system venv client contract-tools build image image-check fixtures bench clean

# Idempotent: the twin and the map are made on the first start only; a second start
# loads the map's snapshot. Ctrl-C (or SIGTERM) drains and stops the server.
run: build $(TWIN_RENDERED) $(FOG_SCAN)
	@test -f $(MODELS)/manifest.json || { echo "no graphs in $(MODELS)/ (manifest.json, ldr.onnx, lpr.onnx): use make run MODELS=DIR, or export untrained ones: cd training && ../$(PYTHON) -m itdnet_training.export --preset small --threshold 1.0 --out $(abspath $(MODELS))"; exit 1; }
	@$(ITDNET) serve --addr $(ADDR) --data $(DATA) --models $(MODELS) --seed-dataset $(TWIN) --seed-seq 07 & pid=$$!; \
	trap 'kill -TERM $$pid; wait $$pid; exit 0' INT TERM; \
	until curl -sf http://$(ADDR)/readyz >/dev/null; do kill -0 $$pid 2>/dev/null || exit 1; sleep 0.5; done; \
	echo; echo "itdnet is serving on http://$(ADDR) (map kitti-07). Try, from this folder:"; echo; \
	echo "  curl -s http://$(ADDR)/readyz"; \
	echo '  KEY=$$($(ITDNET) keys create --data $(DATA) --name "me-$$(date +%s%N)" --scope write)'; \
	echo '  curl -s -H "Authorization: Bearer $$KEY" http://$(ADDR)/v1/maps'; \
	echo "  # a twin scan in fog that the map holds: match true, top place 07/000100"; \
	echo '  curl -s -X POST -H "Authorization: Bearer $$KEY" -H "Content-Type: application/octet-stream" --data-binary @$(FOG_SCAN) "http://$(ADDR)/v1/maps/kitti-07/query?k=3"'; \
	echo "  # a real KITTI scan: the map is of the synthetic twin, so this one has no true place in it (match false)"; \
	echo '  curl -s -X POST -H "Authorization: Bearer $$KEY" -H "Content-Type: application/octet-stream" --data-binary @$(QUERY_SCAN) "http://$(ADDR)/v1/maps/kitti-07/query?k=3"'; \
	echo '  curl -s -X POST -H "Authorization: Bearer $$KEY" -H "Content-Type: application/octet-stream" --data-binary @$(QUERY_SCAN) "http://$(ADDR)/v1/maps/kitti-07/scans?frame_id=real-07-000000&pose=1,0,0,0,0,1,0,0,0,0,1,0"'; \
	echo "  curl -s http://$(ADDR)/metrics | grep itdnet_query_answers_total"; \
	echo "  open http://$(ADDR)/ui (the operator page: paste the key) and http://$(ADDR)/docs (the API reference)"; \
	echo; echo "(docs/service.md has more; Ctrl-C stops the server.)"; \
	wait $$pid

$(TWIN_RENDERED): | build
	$(ITDNET) simulate --world kitti --seq 07 --stride 5 --out $(TWIN)
	touch $@

$(FOG_SCAN): $(TWIN_RENDERED)
	$(ITDNET) weather $(TWIN)/sequences/07/velodyne/000100.bin --out $(FOG_SCAN) --kind fog --severity moderate

test: lint client contract-tools
	cargo test
	scripts/contract.sh target/debug/itdnet
	cd training && ../$(PYTHON) -m pytest -q
	cd clients/python && ../../$(PYTHON) -m pytest -q
	$(PYTHON) -m pytest -q deploy web

lint: system venv
	cargo fmt --check
	cargo clippy --all-targets -- -D warnings
	$(VENV)/bin/ruff check training scripts clients deploy web
	$(VENV)/bin/ruff format --check training scripts clients deploy web

# The packages of $(1) not installed, in $$missing; then INSTALL_MISSING installs them
# (apt-get update runs only then).
missing_of = missing=$$(for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done)
INSTALL_MISSING = if [ -n "$$missing" ]; then \
		echo "installing:$$missing"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

system:
	@command -v cargo >/dev/null || { echo "cargo not found: install the Rust toolchain (rustup) first"; exit 1; }
	@$(call missing_of,$(SYSTEM_PACKAGES)); \
	python3 -c 'import ensurepip, venv' 2>/dev/null || missing="$$missing python3-venv"; \
	$(INSTALL_MISSING)

venv: system $(VENV)/.installed

$(VENV)/.installed: training/requirements.txt
	test -x $(PYTHON) || python3 -m venv $(VENV)
	$(PYTHON) -m pip install -q --disable-pip-version-check -r training/requirements.txt
	touch $@

# The Python client (clients/python), installed as a user would, with its bag reader's
# rosbags and its odometry's KISS-ICP at the versions its tests ran with; again whenever its
# sources change.
CLIENT_SOURCES := $(shell find clients/python/src -name '*.py') clients/python/pyproject.toml
client: venv $(VENV)/.client-installed

$(VENV)/.client-installed: $(CLIENT_SOURCES)
	$(PYTHON) -m pip install -q --disable-pip-version-check ./clients/python[bag,odometry] \
		rosbags==0.11.9 kiss-icp==1.3.0
	touch $@

# schemathesis at the version the contract was last checked with (scripts/contract.sh).
SCHEMATHESIS := 4.32.5
contract-tools: venv $(VENV)/.schemathesis-$(SCHEMATHESIS)

$(VENV)/.schemathesis-$(SCHEMATHESIS):
	$(PYTHON) -m pip install -q --disable-pip-version-check schemathesis==$(SCHEMATHESIS)
	touch $@

build: system venv
	cargo build --release

# The container image, built with podman from Debian's packages (no registry needed).
image: build
	@$(call missing_of,$(IMAGE_PACKAGES)); $(INSTALL_MISSING)
	$(SUDO) scripts/image.sh

# Runs the image and asks it make run's demo query (needs no more than make image did).
image-check: image $(TWIN_RENDERED) $(FOG_SCAN)
	$(SUDO) scripts/image_check.sh $(TWIN) $(FOG_SCAN)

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
