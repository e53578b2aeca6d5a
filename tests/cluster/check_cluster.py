"""Checks of tests/cluster/slurm_local.sh; each prints one line per check, exits 1 on failure.

  python tests/cluster/check_cluster.py jobs ACCOUNT PARTITION PROFILE_YAML [FIRST-LAST]
      every job SLURM knows (`scontrol show job -o`; a fresh one-node cluster
      with MinJobAge=3600, so exactly the jobs the runs submitted) carries the
      account and partition, asked for memory and a time limit, and COMPLETED
      with exit code 0:0.  Batch jobs (rules relax_batch_<i>, config
      relax_batch; their kept SLURM logs list the outputs): 1 CPU, the time limit
      the sum of the members' runtimes and the memory the largest member's
      (JOB_RESOURCES); prints the fraction of RunTime x CPUs that the
      relaxations' own wall time filled (the batch process times each member
      from its start to its staged outputs written, imports excluded, and
      prints the sum in the job's log) and, for the jobs FIRST to LAST (the run
      of tests/cluster/batch_target.yaml: 40 relaxations of the paper's
      resolution), reports it against issue 31's TARGET_BUSY (a speed goal: a
      measurement, not a gate; it moves with the machine's load) and fails
      below FLOOR_BUSY (a batch job that does not batch).  Group jobs (their kept logs
      name the members): the job reserved the profile's `cores` CPUs, its time
      limit is what its members' runtimes add up to when packed `cores` wide
      (sum over layers of the longest member), its memory the largest member's
      (the plugin runs members one at a time); prints how much of RunTime x
      CPUs the members' own wall time (benchmark files) filled.
  python tests/cluster/check_cluster.py retry RULE FIRST SECOND
      a job FIRST of one RULE job (RULE `batch`: a batch job), cancelled while
      pending (as if the cluster had killed it), and its resubmission SECOND
      (retries: 1): FIRST asked for RULE's memory and runtime (JOB_RESOURCES;
      a batch's as check_jobs computes them), SECOND for twice both
      (profiles/slurm's set-resources; umbrella.pipeline.rulefuncs.batch_resources) and
      COMPLETED with 0:0.
  python tests/cluster/check_cluster.py runs LOCAL_DIR CLUSTER_DIR
      results/tables/runs.parquet of both runs are equal in every column but
      umbrella.study.tables.TIMING_COLUMNS, row for row (matched on RUN_KEY).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

from umbrella.pipeline.rulefuncs import JOB_RESOURCES  # what the relaxation rules ask for at attempt 1


def scontrol_jobs():
    out = subprocess.run(["scontrol", "show", "job", "-o"], capture_output=True, text=True, check=True).stdout
    jobs = []
    for line in out.splitlines():
        if line.strip() and not line.startswith("No jobs"):
            jobs.append(dict(re.findall(r"(\S+?)=(\S*)", line)))
    return jobs


def seconds(limit: str) -> int:
    """SLURM duration [D-]HH:MM:SS -> seconds."""
    days, _, hms = limit.rpartition("-")
    h, m, s = (int(x) for x in hms.split(":"))
    return int(days or 0) * 86400 + h * 3600 + m * 60 + s


def minutes(limit: str) -> int:
    return math.ceil(seconds(limit) / 60)


def group_members(log: Path, workdir: Path):
    """(rule, benchmark file) of every member a group job's log shows starting
    (each appears twice: the job's snakemake and the one srun starts for it)."""
    members, rule = {}, None
    for line in log.read_text().splitlines():
        m = re.match(r"\s*(?:local)?rule (\w+):", line)
        if m:
            rule = m.group(1)
        m = re.match(r"\s*benchmark: (\S+)", line)
        if m and rule:
            members[m.group(1)] = (rule, workdir / m.group(1))
            rule = None
    return list(members.values())


#: issue 31: a SLURM job that relaxes spends at least this much of its run time relaxing -- reported,
#: not asserted: it is a speed goal, and it read 74, 73, 71 and 69.6 % in four runs (2026-12-24; the
#: job's start is fixed, ~7 s, while the relaxations got faster, and the last one ran at load 4.2)
TARGET_BUSY = 0.70
#: the target's batch job fails below this: per-run jobs (before batches) spent 28-29 % of their run
#: time relaxing, so a batch job under half busy is one that stopped batching
FLOOR_BUSY = 0.50
BATCH_SUMMARY = re.compile(r"batch: (\d+) of (\d+) runs relaxed, (\d+) kept; the relaxations' own wall "
                           r"time ([0-9.]+) s of ([0-9.]+) s in this process")


def batch_request(log: Path):
    """(mem_mb, runtime minutes) a batch job's first attempt asks for, from the outputs its
    SLURM log lists (a run with a .frames output is a relax_trajectory member), and the
    member count."""
    m = re.search(r"^\s*output: (.*)$", log.read_text(), re.M)
    outs = m.group(1).split(", ") if m else []
    rows = sum(o.split()[0].endswith(".row.parquet") for o in outs)
    frames = sum(o.split()[0].endswith(".frames.parquet") for o in outs)
    kinds = ["relax"] * (rows - frames) + ["relax_trajectory"] * frames
    if not kinds:
        return None
    return (max(JOB_RESOURCES[k]["mem_mb"] for k in kinds), sum(JOB_RESOURCES[k]["runtime"] for k in kinds),
            len(kinds))


def check_batch(j, log: Path, full: bool):
    """The problems of one batch job (its log read); prints its line."""
    jid, failures = j["JobId"], []
    req = batch_request(log)
    summary = BATCH_SUMMARY.search(log.read_text())
    if req is None or summary is None:
        return [f"batch job {jid}: no outputs or no batch summary in its log {log}"]
    mem, runtime, n = req
    relaxed, members, kept, busy, process = (float(x) for x in summary.groups())
    run_s, ncpu = seconds(j["RunTime"]), int(j["NumCPUs"])
    frac = busy / (run_s * ncpu) if run_s else 0.0
    print(f"  batch job {jid} ({log.parent.name}): {n} members, {relaxed:.0f} relaxed, {kept:.0f} kept; "
          f"{ncpu} CPU, TimeLimit {j['TimeLimit']} (members' sum {runtime} min), mem {j['MinMemoryNode']}; "
          f"RunTime {j['RunTime']} = {run_s} s, of which the relaxations' own wall time {busy:.1f} s "
          f"= {frac:.0%} (batch process {process:.1f} s)"
          + (f"; target >= {TARGET_BUSY:.0%} {'met' if frac >= TARGET_BUSY else 'NOT met (reported)'}, "
             f"floor {FLOOR_BUSY:.0%}" if full else ""))
    if members != n:
        failures.append(f"batch job {jid}: {members:.0f} members in its summary, {n} in its outputs")
    if ncpu != 1:
        failures.append(f"batch job {jid}: {ncpu} CPUs, its members run one at a time")
    if minutes(j["TimeLimit"]) != runtime:
        failures.append(f"batch job {jid}: TimeLimit {j['TimeLimit']}, members add up to {runtime} min")
    if j["MinMemoryNode"] != f"{mem}M":
        failures.append(f"batch job {jid}: memory {j['MinMemoryNode']}, largest member {mem}M")
    if full and (kept or frac < FLOOR_BUSY):
        failures.append(f"batch job {jid}: {kept:.0f} kept, relaxing {frac:.0%} of its run time "
                        f"(a batch relaxes >= {FLOOR_BUSY:.0%}; target {TARGET_BUSY:.0%})")
    return failures


def check_jobs(account, partition, profile_yaml, target=None):
    import yaml

    lo, hi = (int(x) for x in target.split("-")) if target else (0, -1)

    cores = int(yaml.safe_load(Path(profile_yaml).read_text())["cores"])
    jobs = scontrol_jobs()
    failures = []
    if not jobs:
        failures.append("no SLURM job at all")
    groups = batches = 0
    for j in jobs:
        jid = j["JobId"]
        for key, want in (("Account", account), ("Partition", partition), ("JobState", "COMPLETED"),
                          ("ExitCode", "0:0")):
            if j.get(key) != want:
                failures.append(f"job {jid} ({j.get('Comment')}): {key}={j.get(key)}, expected {want}")
        if j.get("TimeLimit") in (None, "UNLIMITED") or j.get("MinMemoryNode") in (None, "0"):
            failures.append(f"job {jid}: TimeLimit={j.get('TimeLimit')} MinMemoryNode={j.get('MinMemoryNode')}")
        log = Path(j.get("StdOut", ""))
        if "rule_relax_batch_" in str(log):
            batches += 1
            full = lo <= int(jid) <= hi
            failures += check_batch(j, log, full) if log.is_file() else [f"batch job {jid}: no log {log}"]
            continue
        if "group_" not in str(log):
            continue
        groups += 1
        workdir = Path(j["WorkDir"])
        members = group_members(log, workdir) if log.is_file() else []
        if not members:
            failures.append(f"group job {jid}: no members in its log {log}")
            continue
        ncpu = int(j["NumCPUs"])
        runtimes = sorted((JOB_RESOURCES[r]["runtime"] for r, _ in members), reverse=True)
        want_limit = sum(runtimes[::cores])      # layers `cores` wide, longest first
        missing = [str(tsv) for _, tsv in members if not tsv.is_file()]
        if missing:
            failures.append(f"group job {jid}: no benchmark file for {len(missing)} members, e.g. {missing[0]}")
            continue
        busy = sum(float(tsv.read_text().splitlines()[1].split("\t")[0]) for _, tsv in members)
        want_mem = max(JOB_RESOURCES[r]["mem_mb"] for r, _ in members)   # one member at a time
        print(f"  group job {jid}: {len(members)} members, {ncpu} CPUs, TimeLimit {j['TimeLimit']} "
              f"(members packed {cores} wide: {want_limit} min), mem {j['MinMemoryNode']}, "
              f"RunTime {j['RunTime']}; the members' own wall time is {busy:.0f} s "
              f"= {busy / (seconds(j['RunTime']) * ncpu):.0%} of it x CPUs")
        if ncpu != cores:
            failures.append(f"group job {jid}: {ncpu} CPUs, profile cores {cores}")
        if minutes(j["TimeLimit"]) != want_limit:
            failures.append(f"group job {jid}: TimeLimit {j['TimeLimit']}, members add up to {want_limit} min")
        if j["MinMemoryNode"] != f"{want_mem}M":
            failures.append(f"group job {jid}: memory {j['MinMemoryNode']}, largest member {want_mem}M")
    if target and not any(lo <= int(j["JobId"]) <= hi and "rule_relax_batch_" in j.get("StdOut", "")
                          for j in jobs):
        failures.append(f"no batch job among the target jobs {target}")
    for f in failures:
        print("FAIL", f)
    print(f"jobs: {len(jobs)} SLURM jobs ({batches} batch jobs, {groups} group jobs), account {account}, "
          f"partition {partition}: "
          f"{'ok' if not failures else f'{len(failures)} problems'}")
    return not failures


def check_retry(rule, first, second):
    jobs = {j["JobId"]: j for j in scontrol_jobs()}
    if rule == "batch":  # the retry's log lists the batch's outputs (the first never ran)
        req = batch_request(Path(jobs[second]["StdOut"])) if second in jobs else None
        if req is None:
            print(f"FAIL job {second}: no batch outputs in its log")
            return False
        base = dict(mem_mb=req[0], runtime=req[1])
    else:
        base = JOB_RESOURCES[rule]
    want = {first: ("CANCELLED", 1), second: ("COMPLETED", 2)}
    failures = []
    for jid, (state, attempt) in want.items():
        j = jobs.get(jid)
        if j is None:
            failures.append(f"job {jid}: not known to SLURM")
            continue
        got = (j.get("JobState"), j.get("MinMemoryNode"), minutes(j.get("TimeLimit", "0:0:0")))
        expect = (state, f"{base['mem_mb'] * attempt}M", base["runtime"] * attempt)
        print(f"  attempt {attempt}: job {jid} {got[0]}, memory {got[1]}, time limit {got[2]} min")
        if got != expect:
            failures.append(f"job {jid}: (state, memory, minutes) {got}, expected {expect}")
        if state == "COMPLETED" and j.get("ExitCode") != "0:0":
            failures.append(f"job {jid}: exit code {j.get('ExitCode')}")
    for f in failures:
        print("FAIL", f)
    return not failures


def check_runs(local_dir, cluster_dir):
    import pandas as pd
    from umbrella.study.tables import RUN_COLUMNS, RUN_KEY, TIMING_COLUMNS

    tables = {}
    for name, d in (("local", local_dir), ("cluster", cluster_dir)):
        t = pd.read_parquet(Path(d) / "results/tables/runs.parquet")
        if list(t.columns) != list(RUN_COLUMNS):
            print(f"FAIL {name} runs.parquet columns differ from RUN_COLUMNS")
            return False
        tables[name] = t.drop(columns=list(TIMING_COLUMNS)).sort_values(list(RUN_KEY)).reset_index(drop=True)
    a, b = tables["local"], tables["cluster"]
    if len(a) != len(b) or not a[list(RUN_KEY)].equals(b[list(RUN_KEY)]):
        print(f"FAIL runs differ: {len(a)} local rows, {len(b)} cluster rows")
        return False
    differ = [c for c in a.columns if not a[c].equals(b[c])]
    for c in differ:
        print(f"FAIL column {c}: {int((a[c] != b[c]).sum())} rows differ")
    print(f"runs: {len(a)} rows x {len(a.columns)} columns (all but {', '.join(TIMING_COLUMNS)}) "
          f"{'identical' if not differ else 'DIFFER'} between local --cores 2 and SLURM")
    # the SLURM run's Snakemake starts no warm worker (umbrella.pipeline.smk.runs_jobs_here is false
    # for a cluster executor): every relaxation ran in-process, as a member of a batch job
    logs = sorted((Path(cluster_dir) / "results/logs/runs").rglob("*.log"))
    modes = [m.group(1) for p in logs
             for m in [re.search(r"job process \d+ \((forked by the warm worker|in-process)[,)]", p.read_text())]
             if m]
    warm = modes.count("forked by the warm worker")
    batched = sum("batch member" in p.read_text() for p in logs)
    print(f"runs: {len(modes)} relaxation logs under SLURM, {warm} forked by a warm worker, "
          f"{batched} batch members")
    if warm or not modes or batched != len(logs):
        print("FAIL a relaxation under SLURM was forked by a warm worker or not in a batch (or no log says)")
        return False
    return not differ


if __name__ == "__main__":
    what, *rest = sys.argv[1:]
    ok = {"jobs": check_jobs, "runs": check_runs, "retry": check_retry}[what](*rest)
    sys.exit(0 if ok else 1)
