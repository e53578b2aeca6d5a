# Picked up automatically (top-level Snakefile => profiles/default/).
cores: 2
scheduler: greedy          # the ILP scheduler takes minutes on thousands of jobs
rerun-incomplete: true
printshellcmds: false
show-failed-logs: true
default-resources:
  mem_mb: 2000
  runtime: 30
set-resources:
  base_mesh:
    mem_mb: 4000
