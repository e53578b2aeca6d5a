# The paper's sweeps with exact (conforming) cut faces at a converged resolution
# (docs/refinement.md, "What survives refinement"):
#   snakemake --cores 2 --configfile config/converged.yaml
# Everything it makes (meshes, runs, tables, figures, logs) is written below `workdir`
# (converged/results/...), never into the paper's results/: run paths name the cut, the
# angle and the mesh but not the resolution or the cut-face mode.
# Given with --configfile it replaces the shipped study (sweeps are not merged); the scenes
# beyond the paper are left out.

workdir: converged

refinement:
  # `snakemake --cores 2 refinement_compare --configfile config/converged.yaml`: this study's
  # Fig. 3d beside the paper study's (run `snakemake --cores 2` first), path relative to workdir
  compare_with: ../results/tables/runs.parquet

mesh:
  points_per_surface: 2000      # exact faces: the alpha ratio moves < 0.02 per doubling from 1000 on (docs/refinement.md)
  cut_faces: exact
  cross_neighbours: 3
  seed: 20251213

relax:
  solver: newton
  force_tol: 1.0e-6

metrics:
  tip_z: [0.02, 0.2]
  tip_z_wide: [0.02, 0.5]
  proper_band: [-0.1, 0.1]

sweeps:
  # Fig. 2c-e, Fig. 3, Supp. S1: 30 deg linear cut, contractile, p in {1,2,3,1/2}, 3 meshes
  contractile_linear30:
    cut: linear
    angle: [30]
    meshes: 3
    p: [1.0, 2.0, 3.0, 0.5]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  # Fig. 2f-h: radially extensile, p = 1
  extensile_linear30:
    cut: linear
    angle: [30]
    meshes: 1
    p: [1.0]
    lambda0: [1.1, 1.125, 1.15, 1.175, 1.2]
    lambdaR: [1.0, 1.025, 1.05, 1.075]
  # Fig. 4: 30 deg logarithmic spiral cut, single runs
  contractile_spiral30:
    cut: spiral
    angle: [30]
    meshes: 1
    p: [1.0, 2.0, 3.0, 0.5]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  # Fig. 5a, 5b: 15 and 45 deg linear cuts, p = 1
  contractile_linear15:
    cut: linear
    angle: [15]
    meshes: 1
    p: [1.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  contractile_linear45:
    cut: linear
    angle: [45]
    meshes: 1
    p: [1.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  # Fig. 5c-d, Supp. S2: cut-angle series
  cut_angles:
    cut: [linear, spiral]
    angle: [30, 60, 90, 120, 150, 180, 210, 240]
    meshes: 1
    p: [2.0]
    lambda0: [0.875]
    lambdaR: [0.95]

figures:
  contractile: contractile_linear30
  extensile: extensile_linear30
  spiral: contractile_spiral30
  linear15: contractile_linear15
  linear45: contractile_linear45
  angles: cut_angles
  marked: [[0.9, 0.975], [0.825, 0.975], [0.8, 0.925]]   # Fig. 3a: under, proper, over
  example: [0.825, 0.975, 1.0]                          # Fig. 2b: lambda0, lambdaR, p
