# Two commands do all set-up on a fresh machine:
#   make demo   installs, generates a small mixed-quality Lift dataset in simulation, runs S2I, writes the
#               cleaned dataset and a report under demo_out/
#   make test   installs and runs the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.s2i-installed
DEMO := demo_out

.PHONY: install demo test test-fast clean

install: $(STAMP)

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# torch/torchvision first, pinned: unpinned they would pull a several-GB CUDA build.
	$(BIN)/python -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/python -m pip install -q -e ".[all]"
	# lerobot 0.4.4 declares torch<2.11 and numpy>=2 (through rerun-sdk), which robosuite's numpy<2
	# excludes; its dataset code works here, so it is installed without its declared dependencies
	# (the [lerobot] extra brings the ones its dataset code needs).
	$(BIN)/python -m pip install -q --no-deps lerobot==0.4.4
	touch $(STAMP)

demo: install
	mkdir -p $(DEMO)
	$(BIN)/s2i sim generate --task lift --num-demos 30 --seed 0 --expert-demos 3 -o $(DEMO)/lift_mixed.hdf5 --overwrite
	$(BIN)/s2i run $(DEMO)/lift_mixed.hdf5 --expert $(DEMO)/lift_mixed_expert.hdf5 -o $(DEMO)/lift_s2i.hdf5 --overwrite
	@echo "cleaned dataset: $(DEMO)/lift_s2i.hdf5   report: $(DEMO)/lift_s2i_s2i/report/index.html"

test: install
	$(BIN)/python -m pytest -q

test-fast: install
	$(BIN)/python -m pytest -q -m "not slow"

clean:
	rm -rf $(DEMO) .pytest_cache
