# integer_ros: the README's commands. `make demo` and `make test` create .venv if missing.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
BIN := $(VENV)/bin
# DDS stays on loopback, always; each run gets its own domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export FASTRTPS_DEFAULT_PROFILES_FILE := $(abspath config/fastdds_shm.xml)
DOMAIN := $(shell echo $$(( (RANDOM % 200) + 1 )))
SAMPLE_BAG ?= bags/sample_hdl64
PYTEST_ARGS ?= -m "not slow"

.PHONY: venv system-deps demo lint test test-slow test-all colcon sample-bag kitti-bag clean

# Debian's libusb-1.0-0: open3d cannot be imported without it. Installed here when make runs
# as root (or with password-less sudo); otherwise one line says what to run.
LDCONFIG ?= /sbin/ldconfig
APT_GET ?= apt-get
LIBUSB_HINT := sudo apt-get install -y libusb-1.0-0
system-deps:
	@$(LDCONFIG) -p 2>/dev/null | grep -q 'libusb-1\.0\.so\.0' && exit 0; \
	if [ "$$(id -u)" = 0 ]; then SUDO=; elif sudo -n true 2>/dev/null; then SUDO="sudo -n"; \
	else echo "integer_ros needs libusb-1.0-0 (open3d): run '$(LIBUSB_HINT)', then make again" >&2; exit 2; fi; \
	echo "installing Debian's libusb-1.0-0 (open3d needs it to import)"; \
	{ DEBIAN_FRONTEND=noninteractive $$SUDO $(APT_GET) update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO $(APT_GET) install -y -qq libusb-1.0-0 >/dev/null; } || \
	{ echo "installing libusb-1.0-0 failed: run '$(LIBUSB_HINT)', then make again" >&2; exit 2; }

$(VENV)/.installed: requirements.txt requirements-ros.txt setup.py | system-deps
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt -r requirements-ros.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $@

venv: system-deps $(VENV)/.installed

demo: venv
	ROS_DOMAIN_ID=$(DOMAIN) $(BIN)/integer-ros demo --bag $(SAMPLE_BAG)

lint: venv
	$(BIN)/ruff check .

# INTEGER_ROS_REQUIRE_ROS=1: a broken ROS stack fails the run instead of skipping its tests.
test: venv lint
	INTEGER_ROS_REQUIRE_ROS=1 ROS_DOMAIN_ID=$(DOMAIN) $(PY) -m pytest -q $(PYTEST_ARGS)

# The slow checks (DDP, kill -9, adapt experiment and soak, memory, shipped-weights regression).
test-slow: venv
	INTEGER_ROS_REQUIRE_ROS=1 ROS_DOMAIN_ID=$(DOMAIN) $(PY) -m pytest -q -m slow

test-all: PYTEST_ARGS :=
test-all: test

colcon: venv
	rm -rf build install log
	$(BIN)/colcon build --base-paths . && \
	  ROS_DOMAIN_ID=$(DOMAIN) $(BIN)/colcon test --base-paths . --return-code-on-test-failure \
	  --pytest-args -m "not slow"

# Regenerate the bundled sample bag from the simulator (see bags/README.md).
sample-bag: venv
	bash bags/make_sample_bag.sh

# Convert a real KITTI odometry sequence: make kitti-bag KITTI=/data/kitti/sequences/08
kitti-bag: venv
	test -n "$(KITTI)" || (echo "set KITTI=/path/to/sequences/NN" && exit 2)
	$(BIN)/integer-ros convert-kitti $(KITTI) bags/kitti_$(notdir $(KITTI))

# Train the student on one CUDA GPU in ~10 min, from the repo alone (simulates its data):
# make train-gpu OUT=results/gpu   (DEVICE=cpu STEPS=2 FRAMES=4: a CPU smoke run)
.PHONY: train-gpu
train-gpu:
	test -n "$(OUT)" || (echo "set OUT=/path/to/results" && exit 2)
	bash scripts/train_gpu.sh $(OUT)

clean:
	rm -rf build install log results .pytest_cache
