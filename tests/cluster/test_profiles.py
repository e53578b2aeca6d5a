"""profiles/slurm's settings survive Snakemake's profile merging (no SLURM needed).

With a top-level Snakefile, Snakemake loads the workflow profile
``profiles/default`` under any ``--profile`` and lets each of its top-level keys
replace the other profile's (whole lists: its ``default-resources`` once dropped
the slurm account and partition, and its ``cores: 2`` capped every group job at
2 CPUs).  These tests parse the command line exactly as ``snakemake`` does
(``snakemake.cli.parse_args``) and check what the slurm profile sets is what the
run gets, both as documented (``--profile``) and as workflow profile.
tests/cluster/slurm_local.sh checks the same on a real SLURM (scontrol show job).
"""

from pathlib import Path

import pytest
import yaml
from snakemake.cli import parse_args

ROOT = Path(__file__).resolve().parents[2]


def _profile(name):
    return yaml.safe_load((ROOT / "profiles" / name / "config.yaml").read_text())


def test_default_profile_shares_only_equal_keys_with_slurm():
    default, slurm = _profile("default"), _profile("slurm")
    clash = {k: (default[k], slurm[k]) for k in set(default) & set(slurm) if default[k] != slurm[k]}
    assert not clash, f"profiles/default overrides profiles/slurm on {clash}"


@pytest.mark.parametrize("flag", ["--profile", "--workflow-profile"])
def test_slurm_settings_reach_the_run(flag, monkeypatch):
    monkeypatch.chdir(ROOT)
    monkeypatch.delenv("SNAKEMAKE_PROFILE", raising=False)
    slurm = _profile("slurm")
    _, args = parse_args([flag, "profiles/slurm", "-n"])
    assert args.executor == "slurm"
    expected = [f"{k}={v}" for k, v in slurm["default-resources"].items()]
    got = [a for a in args.default_resources.args if not a.startswith("tmpdir=")]  # snakemake's own
    assert sorted(got) == sorted(expected)
    assert "slurm_account=your_account" in expected and "slurm_partition=your_partition" in expected
    assert args.cores == slurm["cores"]
    assert int(args.jobs) == slurm["jobs"]
    assert args.local_cores == slurm["local-cores"]
    assert dict(args.groups) == slurm["groups"]
    assert dict(args.group_components) == slurm["group-components"]


def test_group_width_matches_how_the_plugin_runs_a_group():
    """A group job reserves `cores` CPUs, but snakemake-executor-plugin-slurm
    starts the group's snakemake with `--jobs 1` (members one after another):
    any width above 1 leaves reserved CPUs idle.  If the plugin changes, this
    fails and the width can be revisited."""
    import inspect

    from snakemake_executor_plugin_slurm import Executor

    runs_one_at_a_time = "--jobs 1" in inspect.getsource(Executor.additional_general_args)
    assert runs_one_at_a_time == (_profile("slurm")["cores"] == 1)


def test_a_retry_doubles_the_relaxations_resources():
    """profiles/slurm's set-resources (as Snakemake parses and evaluates them) ask for
    umbrella.pipeline.rulefuncs.JOB_RESOURCES x attempt, for every rule and resource there."""
    from umbrella.pipeline.rulefuncs import JOB_RESOURCES

    _, args = parse_args(["--profile", str(ROOT / "profiles" / "slurm"), "-n"])
    got = args.set_resources
    assert set(got) == set(JOB_RESOURCES)
    for rule, base in JOB_RESOURCES.items():
        assert set(got[rule]) == set(base), rule
        for name, value in base.items():
            for attempt in (1, 2, 3):
                r = got[rule][name].evaluate({}, input=[], attempt=attempt, threads=1, rulename=rule,
                                             async_run=None)
                assert r.value == value * attempt, (rule, name, attempt)


def test_the_rules_declare_their_first_attempts_resources(tmp_path):
    """A dry run (default profile) plans every relaxation with JOB_RESOURCES as plain
    values: the table is what the rules use, not a copy of it."""
    import re
    import subprocess
    import sys

    from umbrella.pipeline.rulefuncs import JOB_RESOURCES

    p = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--configfile", "config/test.yaml",
                        "--directory", str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    seen = {}
    for rule, res in re.findall(r"^rule (\w+):\n(?:    .*\n)*?    resources: (.*)$", p.stdout, re.M):
        if rule in JOB_RESOURCES:
            vals = dict(kv.split("=", 1) for kv in res.split(", "))
            seen.setdefault(rule, set()).add(tuple(vals[k] for k in JOB_RESOURCES[rule]))
    # config/test.yaml has both kinds of relaxation (its trajectory scene: relax_trajectory)
    assert seen == {rule: {tuple(str(v) for v in base.values())} for rule, base in JOB_RESOURCES.items()}


def test_slurm_profile_batches_the_relaxations(monkeypatch):
    """profiles/slurm asks for batches (config relax_batch; docs/cluster.md), and the value it
    sets is one the config schema accepts and reads as that integer."""
    from umbrella.study import config as C

    monkeypatch.chdir(ROOT)
    _, args = parse_args(["--profile", "profiles/slurm", "-n"])
    assert list(args.config) == ["relax_batch=40"]
    cfg = C.load(ROOT / "config" / "config.yaml", overrides=dict(a.split("=", 1) for a in args.config))
    assert cfg["relax_batch"] == 40
