#!/usr/bin/env bash
# Install everything and run the tests and the workflow checks (README's test command).
set -euo pipefail
cd "$(dirname "$0")/.."
if command -v apt-get >/dev/null && ! ldconfig -p | grep -q libusb-1.0.so.0; then
    (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) >/dev/null
fi
python3 -m venv .venv
. .venv/bin/activate
pip install -q --disable-pip-version-check -r environment.txt
export MPLBACKEND=Agg
python -m pytest -q tests
# the workflow itself: dry run of the full paper config, lint, tiny end-to-end run
snakemake -n --quiet rules >/dev/null
snakemake --lint
out=$(mktemp -d)
snakemake --cores 2 --configfile config/test.yaml --directory "$out"
python tests/check_outputs.py "$out"
snakemake --cores 2 --configfile config/test.yaml --directory "$out" -n 2>&1 | tee "$out/rerun.txt" | tail -1
grep -q "Nothing to be done" "$out/rerun.txt"
echo "workflow: 4 passed, 0 failed"
