# Two commands on a fresh machine with Python 3.10-3.13 and make:
#   make demo   create .venv, install everything, run the main job on a bundled example
#   make test   same environment, whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= demo_out
# DDS stays on loopback on every target that may start rclpy.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_PYTHON_CHECK_FIELDS := 1
export MPLBACKEND := Agg

.PHONY: demo test bench venv clean lint validate
venv: $(STAMP) $(VENV)/COLCON_IGNORE

# colcon's package discovery must never crawl the venv (it holds the package.xml of every ROS
# package installed from PyPI).
$(VENV)/COLCON_IGNORE: $(STAMP)
	@touch $@

$(STAMP): requirements.txt setup.py setup.cfg
	@$(PYTHON) -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if (3, 10) <= v < (3, 14) \
	    else "make: the ROS 2 Jazzy wheels need CPython 3.10-3.13, $(PYTHON) is %d.%d: " \
	    "run make PYTHON=python3.12 (or another 3.10-3.13) $(MAKECMDGOALS)" % v)'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip>=23'
	$(BIN)/python -m pip install --quiet -r requirements.txt
	@# setuptools warns on every editable install about same-named folders (none here)
	PYTHONWARNINGS=ignore:::setuptools.command.editable_wheel \
	    $(BIN)/python -m pip install --quiet --no-build-isolation --no-deps -e .
	@touch $(STAMP)

demo: venv
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-61} $(BIN)/python -m nodes.cli.demo --out $(OUT)

test: venv
	ROS_DOMAIN_ID=$${ROS_DOMAIN_ID:-62} $(BIN)/python -m pytest -q -p no:cacheprovider test

bench: venv
	$(BIN)/python bench/run_all.py

validate: venv
	$(BIN)/python -m nodes.cli validate all --write docs/validation.md

lint: venv
	$(BIN)/python -m flake8 energy_models nodes test bench

clean:
	rm -rf $(VENV) build install log $(OUT) *.egg-info
