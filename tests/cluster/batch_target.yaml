# The cluster check's measured target (tests/cluster/slurm_local.sh, docs/cluster.md): one batch
# job of 40 relaxations of the paper's resolution (2,000 points/surface, one mesh), as the paper
# study's batches are, so that its run time is what a real batch job's is: the relaxations'
# own work against one SLURM job's start (check_cluster.py jobs: 70 % target reported, >= 50 %
# asserted).  The tiny study's
# relaxations (400 points) take ~0.2 s each: 40 of them are shorter than a job's start.
mesh:
  points_per_surface: 2000
scenes:
  baseline: {}
sweeps:
  batch_target:
    cut: linear
    angle: [30]
    p: [0.5, 1.0, 2.0, 3.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.95, 0.975]
figures:
  contractile: null
  extensile: null
  spiral: null
  linear15: null
  linear45: null
  angles: null
