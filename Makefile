# Quick start:  make demo   (install into .venv, slice the bundled example)
#               make test   (install test extras and system programs where allowed, run the whole suite)
# Installs take the exact versions in constraints.txt (refresh: make test-latest, then make lock).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
# PIP_CONSTRAINT, not -c: pip passes it on to the isolated build of our editable install too
PIP_INSTALL = PIP_CONSTRAINT=$(CURDIR)/constraints.txt $(BIN)/pip install --quiet

OCTOPRINT_VENV := .venv-octoprint
.PHONY: demo test venv bytecode bench lock test-latest clean

$(BIN)/stl2gcode: pyproject.toml constraints.txt
	@$(PYTHON) -c 'import sys; sys.exit("stl2gcode needs Python >= 3.11, found " + sys.version.split()[0]) if sys.version_info < (3, 11) else None'
	$(PYTHON) -m venv $(VENV)
	$(PIP_INSTALL) --upgrade pip setuptools
	$(PIP_INSTALL) -e '.[report]'
	@touch $@

venv: $(BIN)/stl2gcode

# the editable install does not precompile, and with PYTHONDONTWRITEBYTECODE set (as on our machines)
# every command would compile our modules again: ~0.1 s of start-up
bytecode: venv
	@$(BIN)/python -m compileall -q -j 0 holeopt gcodegen plugin twin

demo: bytecode
	@mkdir -p out
	$(BIN)/stl2gcode examples/bracket.stl -o out/bracket.gcode --requirements examples/bracket_requirements.toml --summary out/bracket.json

test: bytecode $(OCTOPRINT_VENV)/bin/octoprint
	$(PIP_INSTALL) -e '.[test,report]'
	bash scripts/system-deps.sh
	$(BIN)/python -m pytest -q

# OctoPrint (tests/test_hosts.py runs its `octoprint analysis gcode`) pins versions of its own that do not
# fit ours: it gets a venv of its own, every package pinned in constraints-octoprint.txt
$(OCTOPRINT_VENV)/bin/octoprint: constraints-octoprint.txt
	$(PYTHON) -m venv $(OCTOPRINT_VENV)
	PIP_CONSTRAINT=$(CURDIR)/constraints-octoprint.txt $(OCTOPRINT_VENV)/bin/pip install --quiet OctoPrint
	@touch $@

bench: bytecode
	$(PIP_INSTALL) -e '.[test,bench]'
	$(BIN)/python bench/run_all.py

# rewrite constraints.txt from the newest versions pyproject.toml allows
lock:
	bash scripts/lock.sh $(PYTHON)

# the whole suite on the newest versions pyproject.toml allows, in a venv of its own (.venv-latest)
test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	PIP_CONSTRAINT= .venv-latest/bin/pip install --quiet --upgrade pip setuptools
	PIP_CONSTRAINT= .venv-latest/bin/pip install --quiet --upgrade --upgrade-strategy eager -e '.[test,report]'
	.venv-latest/bin/pip freeze --exclude-editable
	.venv-latest/bin/python -m pytest -q

clean:
	rm -rf $(VENV) .venv-latest out build *.egg-info
