#!/usr/bin/env bash
# Reports missing system prerequisites with the exact command that installs them.
set -u
missing=()
command -v python3.11 >/dev/null 2>&1 || python3 -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null || missing+=(python3.11 python3.11-venv python3.11-dev)
command -v cmake >/dev/null 2>&1 || missing+=(cmake)
command -v g++ >/dev/null 2>&1 || missing+=(g++)
command -v make >/dev/null 2>&1 || missing+=(make)
py=$(command -v python3.11 || command -v python3)
if [ -n "$py" ]; then
  "$py" -c 'import sysconfig, os, sys; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' 2>/dev/null \
    || missing+=(python3.11-dev)
  # `venv --help` works without Debian's python3.11-venv; what that package adds is ensurepip,
  # without which `python -m venv` leaves an environment that has no pip
  "$py" -c 'import ensurepip, venv' >/dev/null 2>&1 || missing+=(python3.11-venv)
fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "dmdsm needs these system packages: ${missing[*]}" >&2
  echo "install them with:  sudo apt-get update && sudo apt-get install -y ${missing[*]}" >&2
  exit 1
fi
