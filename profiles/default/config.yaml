# Local runs: picked up automatically (top-level Snakefile => profiles/default/),
#   snakemake --cores 2 [--configfile F.yaml]
# Snakemake also loads this workflow profile under `--profile profiles/slurm`,
# and then every key set here REPLACES that key of the slurm profile (whole
# lists included: a `default-resources` here dropped the slurm account and
# partition).  So only keys that are right for both belong here: no cores
# (on a cluster it is the width of a group job), no jobs, no default-resources,
# set-resources or groups.  Per-rule memory and runtime live in the rules'
# `resources:`; tests/cluster/test_profiles.py checks that no key is shared.
scheduler: greedy          # the ILP scheduler takes minutes on thousands of jobs
rerun-incomplete: true
printshellcmds: false
show-failed-logs: true
