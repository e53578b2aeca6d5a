# The admissible study: the paper's claims once the cut faces cannot pass through each other
# (issue 28; docs/refinement.md, "The admissible study"):
#   snakemake --cores 2 --configfile config/admissible.yaml
#   snakemake --cores 2 refinement_compare --configfile config/admissible.yaml   # Fig. 3d: jagged | exact | exact + contact
# Exact cut faces (converged under refinement) and the converged contact of scene `contact`;
# every contact sweep has its twin without contact (scene baseline: the same runs its `compare`
# figure relaxes), so runs.parquet holds both columns of the claims table. Everything is written below `workdir`
# (admissible/results/...), never into the paper's results/. Given with --configfile it
# replaces the shipped study (sweeps are not merged).

workdir: admissible

refinement:
  # the refinement_compare target: the paper study's runs table (run `snakemake --cores 2`
  # first), path relative to workdir
  compare_with: ../results/tables/runs.parquet

mesh:
  points_per_surface: 2000      # exact faces: the alpha ratio moves < 0.02 per doubling from 1000 on
  cut_faces: exact
  cross_neighbours: 3
  seed: 20251213

relax:
  solver: newton
  force_tol: 1.0e-6

metrics:
  tip_z: [0.02, 0.2]
  tip_z_wide: [0.02, 0.5]
  proper_band: [-0.1, 0.1]      # with contact alpha >= 0: proper = closed at the tips (ratio <= 0.1)

scenes:
  baseline: {}
  contact:                      # barrier contact within 0.02 of its range -> 0 limit at 2,000
    effects: [contact]          # points (docs/benchmarks.md, Contact convergence)
    contact: {method: barrier, distance: 0.03125, stiffness: 1.0}

sweeps:
  # Fig. 3d (and 2c-e, 3a-c): 30 deg linear cut, contractile, p in {1,2,3,1/2}
  contractile_linear30:
    scene: contact
    cut: linear
    angle: [30]
    meshes: 1
    p: [1.0, 2.0, 3.0, 0.5]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  # Fig. 5a, 5b: the cut-angle claim, 15 and 45 deg at the example strain (with contact one
  # point each; their grids without contact below)
  contact_linear15:
    scene: contact
    cut: linear
    angle: [15]
    meshes: 1
    p: [1.0]
    lambda0: [0.825]
    lambdaR: [0.975]
  contact_linear45:
    scene: contact
    cut: linear
    angle: [45]
    meshes: 1
    p: [1.0]
    lambda0: [0.825]
    lambdaR: [0.975]
  # Fig. 5c-d, Supp. S2: the cut-angle series and the closure-law fit
  cut_angles:
    scene: contact
    cut: [linear, spiral]
    angle: [30, 60, 90, 120, 150, 180, 210, 240]
    meshes: 1
    p: [2.0]
    lambda0: [0.875]
    lambdaR: [0.95]

  # the same grids without contact (exact faces, the paper's model)
  exact_linear30:
    cut: linear
    angle: [30]
    meshes: 1
    p: [1.0, 2.0, 3.0, 0.5]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  exact_linear15:
    cut: linear
    angle: [15]
    meshes: 1
    p: [1.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  exact_linear45:
    cut: linear
    angle: [45]
    meshes: 1
    p: [1.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  exact_angles:
    cut: [linear, spiral]
    angle: [30, 60, 90, 120, 150, 180, 210, 240]
    meshes: 1
    p: [2.0]
    lambda0: [0.875]
    lambdaR: [0.95]

figures:
  contractile: contractile_linear30
  extensile: null
  spiral: null
  linear15: exact_linear15       # Fig. 5a, 5b drawn without contact
  linear45: exact_linear45
  angles: cut_angles
  marked: [[0.9, 0.975], [0.825, 0.975], [0.8, 0.925]]   # Fig. 3a: under, proper, over (paper's model)
  example: [0.825, 0.975, 1.0]                          # Fig. 2b: lambda0, lambdaR, p
