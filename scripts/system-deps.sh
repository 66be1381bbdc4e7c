#!/usr/bin/env bash
# Debian programs the integration tests and benchmarks run for real: PrusaSlicer 2.5, CuraEngine and
# Cura 4.13 with Uranium, Xvfb, Chromium, and the locale sources (locales) from which the PrusaSlicer
# viewer test builds en_US.UTF-8. Installed only when running as root with apt-get (CI, or a
# developer who asks with STL2GCODE_SYSTEM_DEPS=1); otherwise the tests that need them skip and say why.
set -euo pipefail
packages=(prusa-slicer cura-engine cura python3-uranium xvfb xauth chromium locales)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
  echo "note: not installing ${missing[*]} (needs root and apt-get); tests that use them will skip" >&2
  exit 0
fi
if [ -z "${CI:-}" ] && [ -z "${STL2GCODE_SYSTEM_DEPS:-}" ]; then
  echo "note: ${missing[*]} missing; set STL2GCODE_SYSTEM_DEPS=1 to install them (CI does)" >&2
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq "${missing[@]}" >/dev/null
