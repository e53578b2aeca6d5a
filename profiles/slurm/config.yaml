# SLURM execution (docs/cluster.md), with snakemake-executor-plugin-slurm
# (installed by environment.txt):
#   snakemake --profile profiles/slurm [--configfile F.yaml]
# EDIT the account and partition below (the only lines to edit).  Do not pass
# --default-resources on the command line: it replaces this whole list (the
# account and partition with it); add or change entries here instead.
# profiles/default (loaded too, and winning on shared keys) sets only keys
# that are right here as well; tests/cluster/test_profiles.py checks that.
executor: slurm
jobs: 100                  # SLURM jobs queued or running at once
# Group width: snakemake packs a group job's members into layers `cores` wide
# and reserves that many CPUs (--cpus-per-task), but the plugin (2.8.0) runs
# the members inside one after another (`--executor slurm-jobstep --jobs 1`),
# so only 1 keeps what a group job reserves busy.  Relaxations are single-
# threaded (one BLAS thread), so a group job is 1 CPU working through its list.
cores: 1
local-cores: 2             # rules run on this host: meshes, tables, figures
scheduler: greedy
rerun-incomplete: true     # resuming: run the same command again
show-failed-logs: true
latency-wait: 60           # shared file system lag
retries: 1                 # a retry asks for twice the memory and runtime:
# the relaxation rules declare their first attempt's (umbrella.pipeline.rulefuncs.JOB_RESOURCES,
# as plain values: fast to plan); here they grow with the attempt
# (tests/cluster/test_profiles.py checks these against that table)
set-resources:
  relax:
    mem_mb: "1000 * attempt"
    runtime: "2 * attempt"
  relax_trajectory:
    mem_mb: "1000 * attempt"
    runtime: "5 * attempt"
default-resources:
  slurm_account: "your_account"      # EDIT: sbatch -A
  slurm_partition: "your_partition"  # EDIT: sbatch -p
  # rules without their own `resources:` (the benchmarks)
  mem_mb: 2000
  runtime: 30              # minutes
# Status command: the plugin asks `sacct` (needs SLURM accounting).  If
# `sacct` answers "accounting storage is disabled", use squeue instead (needs
# MinJobAge >= 120 s, see `scontrol show config | grep MinJobAge`):
#   snakemake --profile profiles/slurm --slurm-status-command squeue
# or uncomment:
# slurm-status-command: squeue
# Relaxations take seconds: 40 of them per SLURM job, relaxed one after another in ONE
# process (config `relax_batch`, rules relax_batch_<i>): no Python or Snakemake start per run.
# A batch job's time limit is the sum of its members' runtimes, its memory the largest
# member's, both times the attempt (umbrella.pipeline.rulefuncs.batch_resources).  A `--config` on the
# command line replaces this line: add relax_batch=40 to it (without, the relaxations run as
# the group jobs below, correct but ~3x slower through SLURM).
config: ["relax_batch=40"]
# Without batches (relax_batch=0), and for the exports:
# bundle `group-components` of them per SLURM job;
# its time limit is the sum of its members' runtimes (2 min per relaxation,
# workflow/rules/relax.smk) and its memory the largest member's.
groups:
  relax: relaxations
  relax_trajectory: relaxations
  export_vtu: relaxations
  export_trajectory: relaxations
group-components:
  relaxations: 40
