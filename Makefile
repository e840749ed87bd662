# mecbot: one entry point for set-up, demo, tests, benchmarks.
#   make demo   set up, build firmware + simulated robot, drive it through ROS
#   make test   set up, build, run every test suite
SHELL := /bin/bash
PYTHON ?= python3
VENV := $(CURDIR)/.venv
VPY := $(VENV)/bin/python
# The ROS wheels look for their resources under AMENT_PREFIX_PATH.
export AMENT_PREFIX_PATH := $(VENV)
export PATH := $(VENV)/bin:$(PATH)
# Keep test and demo traffic on this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

SIM := firmware/build/mecbot-sim
ELF := firmware/build/mecbot.elf

.PHONY: all setup toolchain venv firmware sim demo test test-parallel test-firmware \
        test-python test-python-parallel test-python-serial lint bench soak fuzz fuzz-long clean

all: firmware sim

setup: toolchain venv

toolchain:
	@scripts/setup-toolchain.sh

venv: $(VENV)/.installed $(VENV)/.tf2_msgs $(VENV)/.mecbot_interfaces $(VENV)/.ament_layout

# (after toolchain: the venv needs Debian's python3-venv and python3-dev)
$(VENV)/.installed: requirements.txt setup.py | toolchain
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade "pip" "setuptools<80" wheel
	$(VPY) -m pip install -q -r requirements.txt
	# (no build isolation: the venv's setuptools<80 builds it, no second download)
	$(VPY) -m pip install -q --no-deps --no-build-isolation -e .
	@touch $@

# pip install -e writes neither the ament index entry nor share/mecbot nor lib/mecbot:
# add them (symlinks into this checkout, like colcon --symlink-install) so that
# ros2 run / ros2 launch / get_package_share_directory find the package in the venv.
$(VENV)/.ament_layout: $(VENV)/.installed scripts/install_ament_layout.py setup.py
	$(VPY) scripts/install_ament_layout.py --prefix $(VENV)
	@touch $@

# tf2_msgs has no PyPI wheel: generate TFMessage with the rosidl generators in the venv.
$(VENV)/.tf2_msgs: $(VENV)/.installed scripts/gen_tf2_msgs.py
	AMENT_PREFIX_PATH=$(VENV) $(VPY) scripts/gen_tf2_msgs.py --venv $(VENV)
	@touch $@

# mecbot_interfaces (Move.action, CheckWiring.srv) generated the same way; the script's
# own hash stamp skips the work when nothing changed.
$(VENV)/.mecbot_interfaces: $(VENV)/.installed scripts/gen_interfaces.py \
		$(wildcard mecbot_interfaces/package.xml mecbot_interfaces/*/*.msg \
		mecbot_interfaces/*/*.srv mecbot_interfaces/*/*.action)
	AMENT_PREFIX_PATH=$(VENV) $(VPY) scripts/gen_interfaces.py mecbot_interfaces --venv $(VENV)
	@touch $@

firmware: toolchain
	$(MAKE) -C firmware

sim: firmware
	$(MAKE) -C firmware sim

demo: setup sim
	$(VPY) -m harness.demo --out demo-output

# make test: every suite. Independent suites run side by side (make -j): the
# firmware's host tests and fuzz smoke (compiling: at nice 10) beside pytest on
# PYTEST_WORKERS xdist workers, which runs every test not marked `serial`. Then,
# alone on the machine, pytest runs the tests marked `serial` (they judge
# wall-clock timing on this host; pytest.ini). -Otarget keeps each suite's output
# in one piece in the log.
PYTEST_WORKERS ?= 2
PYTEST := $(VPY) -m pytest test
# worksteal: an idle worker takes tests queued for the other, so neither ends waiting
# while the other still has a long calibration or soak ahead of it.
PYTEST_PARALLEL := $(PYTEST) -n $(PYTEST_WORKERS) --dist worksteal -m 'not serial'

test:
	@$(MAKE) --no-print-directory -j3 -Otarget test-parallel
	@$(MAKE) --no-print-directory test-python-serial

test-parallel: test-firmware test-python-parallel

# (after sim, which builds the firmware: make -C firmware test and the pytest phase
# both need the ELF and the simulator, and two makes building them at once collide,
# e.g. lto1 reading an object the other make is rewriting: "internal compiler error")
test-firmware: toolchain sim
	nice -n 10 $(MAKE) -C firmware test
	nice -n 10 $(MAKE) -C firmware fuzz-smoke

# Both pytest phases, one after the other (what `make test` runs of pytest).
test-python: venv sim
	$(PYTEST_PARALLEL)
	$(PYTEST) -m serial

test-python-parallel: venv sim
	$(PYTEST_PARALLEL)

test-python-serial: venv sim
	$(PYTEST) -m serial

lint: venv
	$(VPY) -m flake8 ros2_mecbot harness test launch scripts setup.py

bench: setup sim
	$(VPY) -m harness.bench --out msg_docs/benchmarks.md

soak: setup sim
	$(VPY) -m harness.soak --minutes $${SOAK_MINUTES:-10} --load $${SOAK_LOAD:-4} --out msg_docs/reliability.md

fuzz: toolchain
	$(MAKE) -C firmware fuzz-smoke

fuzz-long: toolchain
	$(MAKE) -C firmware fuzz-long

clean:
	rm -rf firmware/build build install log demo-output
