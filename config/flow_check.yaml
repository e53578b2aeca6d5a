# The shipped study relaxed by the error-controlled flow (relax.path_rtol): the overdamped
# path of the paper's scheme, followed to its minimum (2-5x the default's iterations).
# Laid over config/config.yaml (no `sweeps` here); run it in its own directory and
# compare which minimum each run found (README "Which minimum"):
#   snakemake --cores 2 --configfile config/flow_check.yaml --directory /tmp/umbrella-flow
#   PYTHONPATH=workflow python -m umbrella.study.tables results/tables/runs.parquet \
#       /tmp/umbrella-flow/results/tables/runs.parquet
relax:
  path_rtol: 0.1
