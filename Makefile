# Two commands do all set-up on a fresh machine:
#   make demo   installs, generates a small mixed-quality Lift dataset in simulation, runs S2I, writes the
#               cleaned dataset and a report under demo_out/
#   make test   installs and runs the test suite
#   make test-lerobot
#               builds a second environment the way a LeRobot user has one (`pip install lerobot`,
#               then s2i into it: numpy 2, lerobot's torch) and runs the suite there
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.s2i-installed
LEROBOT_VENV ?= .venv-lerobot
LEROBOT_BIN := $(LEROBOT_VENV)/bin
LEROBOT_STAMP := $(LEROBOT_VENV)/.s2i-installed
LEROBOT_VERSION ?= 0.4.4
DEMO := demo_out

.PHONY: install install-lerobot demo test test-fast test-lerobot lint clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch/torchvision first, pinned: unpinned they would pull a several-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/python -m pip install -q -e ".[all]"
	touch $(STAMP)

# The `lerobot` package itself is not in .venv: lerobot 0.4 needs numpy>=2 and torch<2.11, the
# simulator numpy<2. Its own client (dataset loader, video decoding, lerobot-train) is tested here,
# in the environment a LeRobot user has: lerobot first, with its own dependencies, then s2i, which
# must change none of them (checked against `pip freeze`) and leave `pip check` clean.
install-lerobot: $(LEROBOT_STAMP)

$(LEROBOT_STAMP): pyproject.toml
	rm -rf $(LEROBOT_VENV)
	$(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_BIN)/python -m pip install -q --upgrade pip
	$(LEROBOT_BIN)/python -m pip install -q lerobot==$(LEROBOT_VERSION)
	$(LEROBOT_BIN)/python -m pip freeze --exclude-editable | sort > $(LEROBOT_VENV)/before.txt
	$(LEROBOT_BIN)/python -m pip install -q -e ".[select,lerobot,zarr,report,test]"
	$(LEROBOT_BIN)/python -m pip freeze --exclude-editable | sort > $(LEROBOT_VENV)/after.txt
	@changed="$$(comm -23 $(LEROBOT_VENV)/before.txt $(LEROBOT_VENV)/after.txt)"; \
	if [ -n "$$changed" ]; then echo "installing s2i changed lerobot's environment:"; echo "$$changed"; exit 1; fi
	$(LEROBOT_BIN)/python -m pip check
	touch $(LEROBOT_STAMP)

demo: install
	mkdir -p $(DEMO)
	$(BIN)/s2i sim generate --task lift --num-demos 30 --seed 0 --expert-demos 3 -o $(DEMO)/lift_mixed.hdf5 --overwrite
	$(BIN)/s2i run $(DEMO)/lift_mixed.hdf5 --expert $(DEMO)/lift_mixed_expert.hdf5 -o $(DEMO)/lift_s2i.hdf5 --overwrite
	@echo "cleaned dataset: $(DEMO)/lift_s2i.hdf5   report: $(DEMO)/lift_s2i_s2i/report/index.html"

test: install
	$(BIN)/python -m pytest -q

# Tests that need robosuite or robomimic skip here; the LeRobot client tests run only here.
test-lerobot: install-lerobot
	HF_HUB_OFFLINE=1 S2I_REQUIRE_LEROBOT=1 $(LEROBOT_BIN)/python -m pytest -q

# ruff (lint and format) and mypy on the product package, as CI runs them.
lint: install
	$(BIN)/ruff check src/s2i
	$(BIN)/ruff format --check src/s2i
	$(BIN)/mypy

test-fast: install
	$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(DEMO) .pytest_cache
