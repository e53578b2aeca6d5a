#!/usr/bin/env bash
# README's test command: install everything, run the tests and the workflow checks.
set -euo pipefail
cd "$(dirname "$0")/.."
bash setup.sh
. .venv/bin/activate
export MPLBACKEND=Agg
python -m pytest -q -p no:cacheprovider tests
# the workflow itself: dry run of the full paper config, lint, tiny end-to-end run
snakemake -n --quiet rules > /dev/null
snakemake benchmarks -n --quiet rules > /dev/null
snakemake --lint
out=$(mktemp -d)
snakemake --cores 2 --configfile config/test.yaml --directory "$out" --quiet rules
python tests/check_outputs.py "$out"
echo "workflow: 4 passed, 0 failed"
