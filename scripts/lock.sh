#!/usr/bin/env bash
# Refresh constraints.txt, the exact versions `make demo`, `make test` and CI install:
#
#     make lock            (or: bash scripts/lock.sh [PYTHON])
#
# Builds a throw-away venv, installs the project with every extra at the newest versions that
# pyproject.toml allows (plus pip and setuptools, which the editable install builds with), and
# freezes it. Run `make test-latest` first to see that the newest allowed set passes; then
# `make lock`, `make test`, and commit constraints.txt with what changed in the commit message.
set -euo pipefail
cd "$(dirname "$0")/.."
python=${1:-$(command -v python3.11 || command -v python3)}
work=$(mktemp -d)
trap 'rm -rf "$work" build' EXIT  # build/: setuptools' leftovers of the non-editable install
"$python" -m venv "$work/venv"
pip=("$work/venv/bin/pip" --quiet --no-cache-dir)
PIP_CONSTRAINT= "${pip[@]}" install --upgrade pip setuptools
PIP_CONSTRAINT= "${pip[@]}" install --upgrade '.[test,report,bench]'
{
  echo "# Exact versions for make demo / make test / CI (pip constraints; see scripts/lock.sh)."
  echo "# Made by: bash scripts/lock.sh, with $("$work/venv/bin/python" -V), on $(uname -sm)."
  "$work/venv/bin/pip" freeze --all --exclude-editable | grep -v -i '^stl2gcode[= ]' | LC_ALL=C sort -f
} > "$work/constraints.txt"
mv "$work/constraints.txt" constraints.txt
echo "wrote constraints.txt ($(grep -c '==' constraints.txt) pinned packages)"
