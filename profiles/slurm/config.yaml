# Cluster execution with snakemake-executor-plugin-slurm (pip install snakemake-executor-plugin-slurm):
#   snakemake --profile profiles/slurm
# Set your account/partition below (or with --default-resources slurm_account=... slurm_partition=...).
executor: slurm
jobs: 200
scheduler: greedy
rerun-incomplete: true
latency-wait: 60
retries: 1
show-failed-logs: true
default-resources:
  slurm_account: "your_account"
  slurm_partition: "your_partition"
  mem_mb: 2000
  runtime: 30              # minutes
  cpus_per_task: 1
set-resources:
  base_mesh:
    mem_mb: 4000
    runtime: 20
  relax:
    mem_mb: 2000
    runtime: 30
# Relaxations take ~1-3 s each: group them so the scheduler is not flooded.
groups:
  relax: relaxations
group-components:
  relaxations: 50
