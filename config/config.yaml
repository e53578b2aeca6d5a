# The paper's study (Materne et al., "Effective strains enable rapid wound
# closure in jellyfish after injury").  Every key but `sweeps` has a default
# in workflow/schemas/config.schema.yaml; only what differs is written here.
# Write floats so YAML reads them as floats: 1.0e-6, not 1e-6.

mesh:
  points_per_surface: 2000      # per surface; see README "What accuracy costs"
  cross_neighbours: 3           # Methods: every point to its 3 nearest on the other surface
  seed: 20251213

relax:
  solver: newton                # fast implicit-flow/Newton solver; `overdamped` is the paper's
  force_tol: 1.0e-6             # converged when max |F| <= force_tol

metrics:
  tip_z: [0.02, 0.2]            # Methods: tips from cut-edge points with z in [0.02, 0.2] z_max
  tip_z_wide: [0.02, 0.5]       # Supp. Fig. S2b
  proper_band: [-0.1, 0.1]      # proper closure

scenes:
  baseline: {}                  # the paper's model: springs only, l_tt = l_zz = 1
  circumferential:              # Discussion: do circumferential strains close wounds?
    lambda_thetatheta: {lambda0: 1.1, lambdaR: 1.05, p: 1.0}
  contact:                      # cut faces cannot pass through each other
    effects: [contact]
    contact: {method: barrier, distance: 0.03125, stiffness: 1.0}   # IPC barrier + CCD; range dhat in mean spring lengths (docs/benchmarks.md *Contact convergence*)
  pinned_apex:                  # apex ring held fixed instead of free floating
    effects: [pin]
    pin: {apex_fraction: 0.05}  # points with r < 0.05 R (both surfaces)
  trajectory:                   # save the relaxation path and animate it (GIF)
    effects: [trajectory]
    trajectory: {frames: 40, grow: 1.5}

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
  # Scenes (beyond the paper)
  scene_uncut:
    scene: baseline
    cut: none
    angle: [30]
    p: [1.0]
    lambda0: [0.825]
    lambdaR: [0.975]
  scene_circumferential:
    scene: circumferential
    cut: linear
    angle: [30]
    p: [1.0]
    lambda0: [1.0]
    lambdaR: [1.0]
  scene_contact:
    scene: contact
    cut: linear
    angle: [30]
    p: [1.0]
    lambda0: [0.8, 0.825, 0.85, 0.875, 0.9]
    lambdaR: [0.925, 0.95, 0.975, 1.0]
  scene_pinned:
    scene: pinned_apex
    cut: linear
    angle: [30]
    p: [1.0]
    lambda0: [0.825]
    lambdaR: [0.975]
  scene_trajectory:
    scene: trajectory
    cut: linear
    angle: [30]
    p: [1.0]
    lambda0: [0.825]
    lambdaR: [0.975]

figures:
  contractile: contractile_linear30
  extensile: extensile_linear30
  spiral: contractile_spiral30
  linear15: contractile_linear15
  linear45: contractile_linear45
  angles: cut_angles
  marked: [[0.9, 0.975], [0.825, 0.975], [0.8, 0.925]]   # Fig. 3a: under, proper, over
  example: [0.825, 0.975, 1.0]                          # Fig. 2b: lambda0, lambdaR, p

# `snakemake --cores 2 benchmarks` (not part of `all`): what accuracy costs.  Its problems,
# study sizes, caps and targets have their defaults in one place, the schema
# (workflow/schemas/config.schema.yaml, section benchmarks); a `benchmarks:` section here
# overrides them key by key, e.g.
#   benchmarks:
#     scaling: {points_per_surface: [1000, 2000, 4000]}
