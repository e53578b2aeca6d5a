#!/usr/bin/env bash
# README's test command: install everything, run the tests and the workflow checks.
set -euo pipefail
cd "$(dirname "$0")/.."
bash setup.sh
. .venv/bin/activate
# ParaView for tests/check_paraview.py (Debian's; renders under xvfb-run) and Chromium for
# tests/check_report.py, only if missing
if ! command -v pvpython >/dev/null || ! command -v xvfb-run >/dev/null || ! command -v xauth >/dev/null \
        || ! command -v chromium >/dev/null; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null && SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq paraview xvfb xauth chromium >/dev/null
fi
export MPLBACKEND=Agg
# every temporary file of the checks in one private directory of this run's (mktemp: 0700),
# removed when they pass (kept, and named, when one fails); the tests may leave nothing there
# but pytest's own directories
TMPDIR=$(mktemp -d)
export TMPDIR
trap 'rc=$?; if [ "$rc" -eq 0 ]; then rm -rf "$TMPDIR"; else echo "temporary files kept in $TMPDIR" >&2; fi' EXIT
python -m pytest -q -p no:cacheprovider tests
left=$(find "$TMPDIR" -mindepth 1 -maxdepth 1 ! -name 'pytest-of-*')
if [ -n "$left" ]; then echo "the tests left temporary files behind: $left" >&2; exit 1; fi
# the workflow itself: dry run of the full paper config, lint, tiny end-to-end run
snakemake -n --quiet rules > /dev/null
snakemake benchmarks -n --quiet rules > /dev/null
snakemake --lint
snakefmt --check Snakefile workflow/rules/
out=$(mktemp -d)
snakemake --cores 2 --configfile config/test.yaml --directory "$out" --quiet rules
python tests/check_outputs.py "$out"
# the documented report and run-by-run comparison, on the tiny study (tests/test_documented.py)
snakemake --configfile config/test.yaml --directory "$out" --report "$out/results/report.html"
# ... opened and clicked through in headless Chromium: every figure shown, with its caption
python tests/check_report.py "$out/results/report.html" config/test.yaml
python -m umbrella.study.tables "$out/results/tables/runs.parquet" "$out/results/tables/runs.parquet" > "$out/compare.txt"
grep -qE '^([0-9]+) of \1 runs in the same minimum' "$out/compare.txt"
# ParaView opens and renders every exported kind (VTU states, PVD series)
python tests/check_paraview.py
echo "workflow: 9 passed, 0 failed"
