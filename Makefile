# One-command setup, demo, tests and benchmarks. Works on a fresh machine with Python >= 3.11
# and access to PyPI: `make setup` creates .venv and installs the pinned dependencies itself.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out
PKGS   := src/auv_msgs_util src/auv_plant_sim src/auv_sonar_servo
# the venv's prefix holds the ROS 2 wheels' ament index (sensor_msgs, ...); a shell that sourced
# install/setup.bash keeps its install/<pkg> prefixes in front of it
VENV_PREFIX := $(abspath $(VENV))
export AMENT_PREFIX_PATH := $(if $(AMENT_PREFIX_PATH),$(if $(findstring $(VENV_PREFIX),$(AMENT_PREFIX_PATH)),$(AMENT_PREFIX_PATH),$(AMENT_PREFIX_PATH):$(VENV_PREFIX)),$(VENV_PREFIX))
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup demo lint test test-evidence test-pure test-graph test-process bench reproduce paper-docs colcon param-docs docs docs-check clean help

help:
	@echo "make setup      create .venv, install requirements/{runtime,test,dev,docs}.txt + the three packages (idempotent)"
	@echo "make demo       run the main job (writes into $(OUT)/)"
	@echo "make lint       ruff (src tests benchmarks tools) and mypy (the files mypy.ini lists)"
	@echo "make test       the fast gate: every test but the long evidence ones, parallel (pytest-xdist)"
	@echo "make test-evidence the long evidence tests (seed ensembles, the paper's claims, long fuzz)"
	@echo "make test-pure  the pure tier: no rclpy Context, no other process (cores, bags, sweeps)"
	@echo "make test-graph the graph tier: rclpy nodes in the test process"
	@echo "make test-process the process tier: tests that start processes (executables, colcon)"
	@echo "make bench      run the benchmarks (ratios measured side by side)"
	@echo "make reproduce  reproduce the paper's Figures 3-10 into $(OUT)/paper"
	@echo "make paper-docs copy $(OUT)/paper/summary.json to docs/ and regenerate the paper tables from it"
	@echo "make colcon     colcon build the three ament_python packages into install/"
	@echo "make param-docs regenerate docs/nodes.md's parameter tables from the nodes' declarations"
	@echo "make docs       build the documentation site into docs/_build/html (warnings are errors)"
	@echo "make docs-check build the site into a temporary folder and check every page, link and image"

setup: $(STAMP)

# requirements/runtime.txt: what the packages import; test.txt: the tests' extra readers and
# references; dev.txt: lint and colcon; docs.txt: the documentation site. constraints.txt pins
# everything they pull in.
REQS := requirements/runtime.txt requirements/test.txt requirements/dev.txt requirements/docs.txt

$(STAMP): $(REQS) constraints.txt $(addsuffix /setup.py,$(PKGS))
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --disable-pip-version-check $(addprefix -r ,$(REQS)) -c constraints.txt
	$(BIN)/python -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation $(addprefix -e ,$(PKGS))
	@touch $@

demo: setup
	$(BIN)/auv-servo run --out $(OUT)/demo --overwrite
	$(BIN)/auv-servo analyze $(OUT)/demo/bag --out $(OUT)/demo/analysis

reproduce: setup
	$(BIN)/auv-servo reproduce --out $(OUT)/paper

paper-docs: setup
	$(BIN)/python tools/paper_docs.py $(OUT)/paper/summary.json

lint: setup
	$(BIN)/ruff check src tests benchmarks tools
	$(BIN)/mypy

# JOBS: pytest-xdist workers, one more than the cores (the process tests spend much of their time
# waiting for the processes they start); each worker leases a ROS domain of its own
JOBS ?= $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 1 )))
test: setup
	$(BIN)/python -m pytest -q -n $(JOBS) -m "not evidence and not docs" tests tools/tests

test-evidence: setup
	$(BIN)/python -m pytest -q -n $(JOBS) -m evidence tests

test-pure test-graph test-process: test-%: setup
	$(BIN)/python -m pytest -q -n $(JOBS) -m "$* and not evidence and not docs" tests tools/tests

bench: setup
	$(BIN)/python benchmarks/run_all.py

colcon: setup
	. $(BIN)/activate && colcon build --base-paths src --build-base build --install-base install

param-docs: setup
	$(BIN)/python tools/param_docs.py docs/nodes.md

# the site: Sphinx + MyST over docs/ (docs/conf.py; its extension docs/_ext/auv_docs.py writes
# the generated pages into docs/_generated/ first)
docs: setup
	$(BIN)/sphinx-build -W --keep-going -b html docs docs/_build/html

docs-check: setup
	$(BIN)/python -m pytest -q -m docs tests/test_docs_site.py

clean:
	rm -rf build install log $(OUT) .pytest_cache
