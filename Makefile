# Quick start:  make demo   (install into .venv, slice the bundled example)
#               make test   (install test extras and system programs where allowed, run the whole suite)
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test venv bytecode bench clean

$(BIN)/stl2gcode: pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit("stl2gcode needs Python >= 3.11, found " + sys.version.split()[0]) if sys.version_info < (3, 11) else None'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[report]'
	@touch $@

venv: $(BIN)/stl2gcode

# the editable install does not precompile, and with PYTHONDONTWRITEBYTECODE set (as on our machines)
# every command would compile our modules again: ~0.1 s of start-up
bytecode: venv
	@$(BIN)/python -m compileall -q -j 0 holeopt gcodegen plugin twin

demo: bytecode
	@mkdir -p out
	$(BIN)/stl2gcode examples/bracket.stl -o out/bracket.gcode --requirements examples/bracket_requirements.toml --summary out/bracket.json

test: bytecode
	$(BIN)/pip install --quiet -e '.[test,report]'
	bash scripts/system-deps.sh
	$(BIN)/python -m pytest -q

bench: bytecode
	$(BIN)/pip install --quiet -e '.[test,bench]'
	$(BIN)/python bench/run_all.py

clean:
	rm -rf $(VENV) out build *.egg-info
