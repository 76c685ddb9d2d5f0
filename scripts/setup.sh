#!/usr/bin/env bash
# Idempotent set-up; silent when there is nothing to do.
#   scripts/setup.sh        the rig host's set: .venv (Python 3.11+) with requirements.txt and
#                           this package (`pip install -e .`: .venv/bin/stewart). No Node.
#   --dev                   the developer set too (./demo, ./test, .ci/run): requirements-dev.txt,
#                           node_modules (npm ci: pyright, the MicroPython VM), typings/ (stubs)
#   --mosquitto             the mosquitto binary (apt-get as root; never started here)
set -euo pipefail
cd "$(dirname "$0")/.."

need_mosquitto=0
dev=0
for arg in "$@"; do
  case "$arg" in
    --mosquitto) need_mosquitto=1 ;;
    --dev) dev=1 ;;
    *) echo "setup: unknown option $arg" >&2; exit 2 ;;
  esac
done

say() { echo "setup: $*" >&2; }
die() { echo "setup: ERROR: $*" >&2; exit 1; }
sha() { sha256sum "$1" | cut -d' ' -f1; }
# Run quietly; show the output only if it fails.
quiet() {
  local log; log=$(mktemp)
  if ! "$@" >"$log" 2>&1; then tail -n 40 "$log" >&2; rm -f "$log"; die "failed: $*"; fi
  rm -f "$log"
}
root_apt() { [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; }
apt_updated=0
apt_install() {
  [ "$apt_updated" = 1 ] || { quiet apt-get update; apt_updated=1; }
  # A policy-rc.d that exits 101 keeps dpkg from starting services (Docker images ship one).
  if [ ! -e /usr/sbin/policy-rc.d ]; then
    printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d && chmod +x /usr/sbin/policy-rc.d
    trap 'rm -f /usr/sbin/policy-rc.d' EXIT
  fi
  DEBIAN_FRONTEND=noninteractive quiet apt-get install -y --no-install-recommends "$@"
}

# Python venv
if ! .venv/bin/python -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  py=""
  for c in python3.11 python3; do
    if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then py=$c; break; fi
  done
  [ -n "$py" ] || die "Python 3.11+ is needed (python3.11 or python3 on PATH)"
  say "creating .venv with $py"
  rm -rf .venv
  if ! "$py" -m venv .venv 2>/dev/null; then
    root_apt || die "'$py -m venv' failed (Debian: apt-get install python3-venv)"
    apt_install python3-venv && rm -rf .venv && quiet "$py" -m venv .venv
  fi
fi
# The Python packages: the host's set, and with --dev the developer's (a stamp per set).
reqs=requirements.txt
[ "$dev" = 1 ] && reqs=requirements-dev.txt
req=$(cat requirements.txt "$reqs" | sha256sum | cut -d' ' -f1)
if [ "$(cat ".venv/.$reqs.sha256" 2>/dev/null)" != "$req" ]; then
  say "pip install -r $reqs"
  quiet .venv/bin/python -m pip install --disable-pip-version-check -r "$reqs"
  echo "$req" >".venv/.$reqs.sha256"
fi
# This checkout as the package `stewart-platform` (editable: the command runs this tree).
pkg=$(cat pyproject.toml setup.py | sha256sum | cut -d' ' -f1)
if [ "$(cat .venv/.stewart.install 2>/dev/null)" != "$PWD $pkg" ]; then
  say "pip install -e . (the stewart command)"
  quiet .venv/bin/python -m pip install --disable-pip-version-check --no-deps -e .
  echo "$PWD $pkg" >.venv/.stewart.install
fi
[ "$dev" = 1 ] || exit 0

# Node.js: the MicroPython WebAssembly VM and pyright (developer set only)
if ! command -v node >/dev/null || ! command -v npm >/dev/null; then
  root_apt || die "node and npm are needed for the developer set (Debian: apt-get install nodejs npm); the rig host needs only scripts/setup.sh without --dev"
  say "apt-get install nodejs npm"
  apt_install nodejs npm
fi
lock=$(sha package-lock.json)
if [ "$(cat node_modules/.package-lock.sha256 2>/dev/null)" != "$lock" ]; then
  say "npm ci"
  quiet npm ci --no-audit --no-fund
  echo "$lock" >node_modules/.package-lock.sha256
fi

# MicroPython stubs for pyright (typings/)
[ -f typings/.installed ] || say "installing the MicroPython stubs into typings/"
quiet .venv/bin/python -m tools.dev.checks stubs

# mosquitto, for tests that start their own broker
if [ "$need_mosquitto" = 1 ] && ! command -v mosquitto >/dev/null && [ ! -x /usr/sbin/mosquitto ]; then
  root_apt || die "mosquitto is needed: install it (Debian: sudo apt-get install mosquitto) or run as root"
  say "apt-get install mosquitto"
  apt_install mosquitto
fi
exit 0
