#!/usr/bin/env bash
# Install everything the workflow needs on Debian (Python 3.11): the system
# library open3d loads (libusb-1.0-0), a virtual environment .venv, and the
# pinned Python packages of environment.txt, then this package (editable).  Idempotent; run as root or with sudo.
set -euo pipefail
cd "$(dirname "$0")"
SUDO=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && SUDO="sudo"
need=()
ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0" || need+=(libusb-1.0-0)
python3 -c "import ensurepip, venv" 2>/dev/null || need+=(python3-venv)
if [ ${#need[@]} -gt 0 ]; then
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check -r environment.txt
# the science package itself, editable: workflow/umbrella (pyproject.toml)
.venv/bin/python -m pip install -q --disable-pip-version-check --no-deps -e .
.venv/bin/python -c "import open3d, snakemake, scipy, pyarrow, seaborn, umbrella"
echo "setup done: . .venv/bin/activate"
