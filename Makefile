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

.PHONY: venv demo test test-all colcon sample-bag kitti-bag clean

$(VENV)/.installed: requirements.txt requirements-ros.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt -r requirements-ros.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $@

venv: $(VENV)/.installed

demo: venv
	ROS_DOMAIN_ID=$(DOMAIN) $(BIN)/integer-ros demo --bag $(SAMPLE_BAG)

test: venv
	ROS_DOMAIN_ID=$(DOMAIN) $(PY) -m pytest -q $(PYTEST_ARGS)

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
