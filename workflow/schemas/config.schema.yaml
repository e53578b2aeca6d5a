$schema: "https://json-schema.org/draft/2020-12/schema"
title: umbrella wound-closure study configuration
description: >
  Every key but `sweeps` has a default here, so a config holding only
  `sweeps:` and the keys it changes is complete.  Unknown keys are refused.
type: object
additionalProperties: false
required: [sweeps]

$defs:
  positive: {type: number, exclusiveMinimum: 0}
  lambda_list:
    type: array
    minItems: 1
    items: {type: number, exclusiveMinimum: 0}
  strain_component:
    description: a constant stretch, or the power law (lambdaR - lambda0) (r/R)^p + lambda0
    oneOf:
      - {type: number, exclusiveMinimum: 0}
      - type: object
        additionalProperties: false
        required: [lambda0, lambdaR]
        properties:
          lambda0: {type: number, exclusiveMinimum: 0}
          lambdaR: {type: number, exclusiveMinimum: 0}
          p: {type: number, minimum: 0, default: 1.0}
  interval:
    type: array
    minItems: 2
    maxItems: 2
    items: {type: number}

properties:
  geometry:
    type: object
    additionalProperties: false
    default: {}
    properties:
      outline:
        description: CSV with columns surface (outer|inner), r, z; null = built-in Clytia outline
        type: [string, "null"]
        default: null
      degree: {type: integer, minimum: 1, maximum: 12, default: 6}
      apex_fraction:
        description: top fraction of the outline replaced by a linear apex piece (0 = none)
        type: number
        minimum: 0
        exclusiveMaximum: 1
        default: 0.05

  mesh:
    type: object
    additionalProperties: false
    default: {}
    properties:
      points_per_surface:
        description: >
          points sampled per surface; below 100 ball pivoting on the Clytia surfaces
          fails to give a disc for most seeds (measured: 23 of 24 at 50, 1 of 60 at 70)
        type: integer
        minimum: 100
        maximum: 200000
        default: 2000
      cross_neighbours: {type: integer, minimum: 1, maximum: 12, default: 3}
      seed: {type: integer, minimum: 0, default: 20251213}
      triangulation:
        enum: [ball_pivoting, delaunay]
        default: ball_pivoting
      spiral_pitch_deg:
        description: pitch angle of the logarithmic spiral (between its tangent and the circle)
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 90
        default: 45.0
      spiral_core:
        description: the spiral cut is radial inside r < spiral_core * R
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.1
      cut_faces:
        description: >
          jagged (the paper): the wedge's points and their base triangles are removed, leaving
          a ragged boundary ~0.7 h outside each wedge face; exact: the faces are sampled and
          triangulated conformingly (every cut-edge point on the cut surface), see docs/refinement.md
        enum: [jagged, exact]
        default: jagged

  relax:
    type: object
    additionalProperties: false
    default: {}
    properties:
      solver: {enum: [newton, overdamped], default: newton}
      # the solvers' options (force_tol, max_iter, path_rtol, linear_solver, dt, tol, max_steps,
      # log_every) are declared once, in umbrella.solve.options (NEWTON, OVERDAMPED: type, range,
      # default, description), and added here by umbrella.study.config.schema()

  metrics:
    type: object
    additionalProperties: false
    default: {}
    properties:
      tip_z:
        description: cut-edge points with z in [a, b] * z_max form the tips
        $ref: "#/$defs/interval"
        default: [0.02, 0.2]
      tip_z_wide:
        description: the wider tip interval of Supp. Fig. S2b
        $ref: "#/$defs/interval"
        default: [0.02, 0.5]
      proper_band:
        description: alpha ratio in [a, b] is proper closure; above under, below over
        $ref: "#/$defs/interval"
        default: [-0.1, 0.1]
      widest_dz:
        description: band half-width Delta z as a fraction of z_max
        type: number
        exclusiveMinimum: 0
        maximum: 0.5
        default: 0.03

  scenes:
    description: named scenes; `baseline` (the paper's model) always exists
    type: object
    default: {}
    propertyNames:
      description: scene names become directory names (results/runs/SCENE/...)
      pattern: "^[A-Za-z0-9_]+$"
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        lambda_thetatheta: {$ref: "#/$defs/strain_component", default: 1.0}
        lambda_zz: {$ref: "#/$defs/strain_component", default: 1.0}
        stiffness:
          type: object
          additionalProperties: false
          default: {}
          properties:
            outer: {type: number, exclusiveMinimum: 0, default: 1.0}
            inner: {type: number, exclusiveMinimum: 0, default: 1.0}
            cross: {type: number, exclusiveMinimum: 0, default: 1.0}
        effects:
          type: array
          default: []
          uniqueItems: true
          items: {enum: [contact, pin, trajectory]}
        contact:
          description: >
            the cut faces cannot pass through each other. method barrier (default): each face's
            wall (the strip between its outer and inner cut-edge curves) repels the points and
            edges of the opposite wall with the IPC barrier kappa/l^2 sum b(d^2, dhat^2), and
            continuous collision detection caps every solver step, so no face point ever
            crosses the opposite wall (umbrella.model.contact). method penalty: the earlier cubic
            penalty on the separation from the opposite face's plane (umbrella.model.effects), whose
            answer follows distance
          type: object
          additionalProperties: false
          default: {}
          properties:
            method:
              description: >
                barrier (IPC barrier + CCD, converges as distance -> 0) or penalty (kept to
                compare with)
              enum: [barrier, penalty]
              default: barrier
            distance:
              description: >
                contact range as a fraction of the mean spring length l: barrier -- the
                activation distance dhat (pairs closer than dhat l repel; the faces stop
                between 0 and dhat l apart, and the answer tends to hard contact as it is
                halved; the default 0.03125 is within 0.02 of the limit at 2,000 points at every
                point of the contact study, docs/benchmarks.md *Contact convergence*); penalty -- its range
                delta (the faces stop about this far apart)
              type: number
              exclusiveMinimum: 0
              maximum: 2
              default: 0.03125
            stiffness:
              description: >
                barrier -- kappa, the barrier's stiffness in units of the spring stiffness
                (smaller lets the faces come closer than dhat); penalty -- k, a face point
                touching the opposite face (s = 0) is pushed back with force k l
              type: number
              exclusiveMinimum: 0
              default: 1.0
        pin:
          type: object
          additionalProperties: false
          default: {}
          properties:
            apex_fraction:
              description: pin points with r < apex_fraction * R
              type: number
              exclusiveMinimum: 0
              maximum: 1
              default: 0.05
        trajectory:
          description: >
            save the relaxation path (frames.parquet) and animate it; with the
            newton solver the frames are its iterates (implicit gradient flow,
            pseudo-time sum h), with overdamped every record_every steps
          type: object
          additionalProperties: false
          default: {}
          properties:
            frames:
              description: at most this many frames are kept (first and last always)
              type: integer
              minimum: 2
              maximum: 500
              default: 40
            grow:
              description: >
                newton: growth factor of the implicit-flow step h per accepted
                step for this scene (the solver's own default otherwise); smaller
                follows the flow more closely with more frames
              type: number
              exclusiveMinimum: 1
              default: 1.5
            record_every:
              description: "overdamped solver: keep a frame every this many steps"
              type: integer
              minimum: 1
              default: 1000

  sweeps:
    description: named sweeps; the run grid is cut x angle x meshes x p x lambda0 x lambdaR
    type: object
    minProperties: 1
    propertyNames:
      description: sweep names become file names (results/figures/scenes/SWEEP_KIND.png)
      pattern: "^[A-Za-z0-9_]+$"
    additionalProperties:
      type: object
      additionalProperties: false
      required: [cut, angle, p, lambda0, lambdaR]
      properties:
        scene: {type: string, default: baseline}
        cut:
          oneOf:
            - {enum: [linear, spiral, none]}
            - type: array
              minItems: 1
              uniqueItems: true
              items: {enum: [linear, spiral, none]}
        angle:
          description: cut opening angles alpha0 in degrees, each in (0, 360)
          type: array
          minItems: 1
          items: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 360}
        meshes: {type: integer, minimum: 1, maximum: 100, default: 1}
        p:
          type: array
          minItems: 1
          items: {type: number, minimum: 0}
        lambda0: {$ref: "#/$defs/lambda_list"}
        lambdaR: {$ref: "#/$defs/lambda_list"}

  figures:
    description: which sweep each figure draws (names from `sweeps`)
    type: object
    additionalProperties: false
    default: {}
    properties:
      contractile: {type: [string, "null"], default: null, description: "30 deg linear, p grid, 3 meshes (Figs 2b-e, 3, S1)"}
      extensile: {type: [string, "null"], default: null, description: "30 deg linear extensile p = 1 (Fig 2f-h)"}
      spiral: {type: [string, "null"], default: null, description: "30 deg spiral, p grid (Fig 4)"}
      linear15: {type: [string, "null"], default: null, description: "15 deg linear (Fig 5a)"}
      linear45: {type: [string, "null"], default: null, description: "45 deg linear (Fig 5b)"}
      angles: {type: [string, "null"], default: null, description: "cut-angle series, linear and spiral (Figs 5c-d, S2)"}
      marked:
        description: the three (lambda0, lambdaR) points marked in Fig. 3a (under, proper, over)
        type: array
        default: [[0.9, 0.975], [0.825, 0.975], [0.8, 0.925]]
        items: {$ref: "#/$defs/interval"}
      example:
        description: the single run of Fig. 2b, (lambda0, lambdaR, p)
        type: array
        minItems: 3
        maxItems: 3
        default: [0.825, 0.975, 1.0]
        items: {type: number}

  export:
    description: files of every run for other tools (ParaView); off by default
    type: object
    additionalProperties: false
    default: {}
    properties:
      vtu:
        description: >
          also write every run's initial and final state as VTU (results/runs/<run>.{initial,final}.vtu:
          both surfaces' triangles, cross springs as lines, displacement, residual force, lambda_rr,
          surface, cut-face flag, per-cell strain and energy), and the relaxation path of every run of
          a `trajectory` scene as a ParaView time series (<run>.trajectory.pvd); docs/outputs.md
        type: boolean
        default: false

  max_runs:
    description: >
      the most relaxations the sweeps may ask for (all sweeps, shared points once); a larger
      study is refused before anything is expanded, with its size and cost.  A dry run costs
      Snakemake ~3 ms and ~20 kB per run (40,000 runs: 116 s, 820 MB), so raise it knowingly
    type: integer
    minimum: 1
    maximum: 10000000
    default: 20000

  relax_batch:
    description: >
      an execution setting (not part of any run's config hash: rows are the same either way):
      0 runs one job per relaxation (rules relax, relax_trajectory; local runs); N >= 1 runs
      the relaxations as jobs of N runs each (rules relax_batch_<i>), relaxed one after another
      in one process, so a cluster job spends its time relaxing instead of starting Python and
      Snakemake per run.  profiles/slurm sets 40 (docs/cluster.md)
    type: integer
    minimum: 0
    maximum: 100000
    default: 0

  workdir:
    description: >
      directory (relative to where snakemake is started, or absolute) that holds this study's
      whole results/ tree instead of the launch directory; set by config/converged.yaml so the
      converged study never overwrites the paper's results (run paths do not name the resolution)
    type: [string, "null"]
    default: null

  refinement:
    description: >
      resolution study of the `benchmarks` target (workflow/rules/refinement.smk,
      docs/refinement.md): every point x cut_faces mode x resolution x mesh is one relaxation
    type: object
    additionalProperties: false
    default: {}
    properties:
      resolutions:
        type: array
        minItems: 2
        uniqueItems: true
        items: {type: integer, minimum: 100, maximum: 200000}
        default: [1000, 2000, 4000, 8000, 16000, 32000]
      meshes: {type: integer, minimum: 1, maximum: 100, default: 3, description: replicates per resolution}
      meshes_at_max: {type: integer, minimum: 1, maximum: 100, default: 1, description: replicates at the finest}
      modes:
        type: array
        minItems: 1
        uniqueItems: true
        items: {enum: [jagged, exact]}
        default: [jagged, exact]
      tol: {type: number, exclusiveMinimum: 0, default: 0.02, description: alpha-ratio change per doubling counted as converged}
      compare_with:
        description: >
          runs table of a jagged study (relative to this study's directory) to draw beside this
          study's Fig. 3d (target `refinement_compare`); null = none
        type: [string, "null"]
        default: null
      points:
        description: named study points
        type: object
        minProperties: 1
        additionalProperties:
          type: object
          additionalProperties: false
          required: [cut, angle, lambda0, lambdaR, p]
          properties:
            cut: {enum: [linear, spiral]}
            angle: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 360}
            lambda0: {type: number, exclusiveMinimum: 0}
            lambdaR: {type: number, exclusiveMinimum: 0}
            p: {type: number, minimum: 0}
        default:
          example: {cut: linear, angle: 30, lambda0: 0.825, lambdaR: 0.975, p: 1.0}
          under: {cut: linear, angle: 30, lambda0: 0.9, lambdaR: 0.975, p: 1.0}
          extensile: {cut: linear, angle: 30, lambda0: 1.15, lambdaR: 1.05, p: 1.0}
          spiral: {cut: spiral, angle: 30, lambda0: 0.825, lambdaR: 0.975, p: 1.0}

  benchmarks:
    description: settings of the `benchmarks` target (not part of `all`; docs/benchmarks.md); a `benchmarks:` section
      overrides these defaults key by key
    type: object
    additionalProperties: false
    default: {}
    properties:
      accuracy:
        type: object
        default: {}
        properties:
          points_per_surface:
            type: [integer, 'null']
            minimum: 100
            default: null
            description: 'null: the study''s mesh.points_per_surface'
          replicate: {type: integer, default: 0}
          alpha_tol: {type: number, default: 0.0001}
          force_tol: {type: number, default: 1.0e-06}
          repeats: {type: integer, default: 3}
          plain_newton: {type: boolean, default: true}
          path_rtol: {type: number, default: 0.1}
          newton_tols:
            type: array
            default: [0.01, 0.001, 0.0001, 1.0e-05, 1.0e-06, 1.0e-07, 1.0e-08, 1.0e-09, 1.0e-10]
          overdamped:
            type: object
            default: {}
            properties:
              dt: {type: number, default: 0.01}
              tols:
                type: array
                default: [0.0001, 1.0e-05, 1.0e-06, 1.0e-07]
              max_steps: {type: integer, default: 2000000}
              cpu_s: {type: number, default: 120.0}
              record_every: {type: integer, default: 2000}
            additionalProperties: false
          baselines:
            type: object
            default: {}
            properties:
              lbfgs:
                type: object
                default: {}
                properties:
                  force_tol: {type: number, default: 1.0e-06}
                  cpu_s: {type: number, default: 60.0}
                  record_every: {type: integer, default: 25}
                  maxcor: {type: integer, default: 10}
                  repeats: {type: integer, default: 2}
                additionalProperties: false
              fire:
                type: object
                default: {}
                properties:
                  force_tol: {type: number, default: 1.0e-06}
                  cpu_s: {type: number, default: 60.0}
                  record_every: {type: integer, default: 50}
                  repeats: {type: integer, default: 2}
                additionalProperties: false
              euler:
                type: object
                default: {}
                properties:
                  force_tol: {type: number, default: 1.0e-06}
                  cpu_s: {type: number, default: 45.0}
                  record_every: {type: integer, default: 2000}
                  safety: {type: number, default: 1.9}
                additionalProperties: false
            additionalProperties: false
        additionalProperties: false
      resolution:
        type: object
        default: {}
        properties:
          problem: {type: string, default: example}
          points_per_surface:
            type: array
            default: [250, 500, 1000, 2000, 4000, 8000, 16000]
          meshes: {type: integer, default: 3}
          alpha_tol: {type: number, default: 0.01}
        additionalProperties: false
      scaling:
        type: object
        default: {}
        properties:
          problem: {type: string, default: example}
          points_per_surface:
            type: array
            default: [1000, 2000, 4000, 8000, 16000, 32000, 50000]
          fit_from: {type: integer, default: 2000}
        additionalProperties: false
      solve:
        type: object
        default: {}
        properties:
          force_tol: {type: number, default: 1.0e-06}
          repeats: {type: integer, default: 3}
          repeat_below: {type: integer, default: 4000}
          repeats_large: {type: integer, default: 2}
          cpu_cap_s: {type: number, default: 1500.0}
        additionalProperties: false
      contact:
        description: >
          contact convergence study (issue 28; `snakemake --cores 2 bench_contact`, docs/benchmarks.md
          *Contact convergence*): exact cut faces, barrier contact at every range x resolution x point,
          each with its no-contact baseline (the solver-time ratio)
        type: object
        default: {}
        properties:
          points_per_surface:
            type: array
            minItems: 1
            items: {type: integer, minimum: 100, maximum: 200000}
            default: [1000, 2000, 4000, 8000, 16000]
            description: resolutions (one mesh each, the study's mesh.seed)
          distances:
            type: array
            minItems: 2
            items: {type: number, exclusiveMinimum: 0, maximum: 2}
            default: [0.25, 0.125, 0.0625, 0.03125, 0.015625]
            description: contact ranges dhat in mean spring lengths (the limit is extrapolated from the two smallest)
          stiffness: {type: number, exclusiveMinimum: 0, default: 1.0, description: barrier kappa of every run}
          timed_distances:
            type: array
            items: {type: number, exclusiveMinimum: 0, maximum: 2}
            default: [0.03125]
            description: ranges whose solves, with the baseline, are timed timing_rounds times (the default range; each must be one of distances)
          timing_rounds:
            type: integer
            minimum: 1
            default: 3
            description: >
              rounds of the timed solves, baseline and contact alternately; solver_cpu_s is the fastest
              (one round's times vary by +-30 % on a shared machine)
          points:
            type: object
            description: the study's parameter points (name -> cut, angle, lambda0, lambdaR, p)
            default:
              example: {cut: linear, angle: 30.0, p: 1.0, lambda0: 0.825, lambdaR: 0.975}
              l0_0.8: {cut: linear, angle: 30.0, p: 1.0, lambda0: 0.8, lambdaR: 0.975}
              open: {cut: linear, angle: 30.0, p: 1.0, lambda0: 1.05, lambdaR: 0.95}
              cut15: {cut: linear, angle: 15.0, p: 1.0, lambda0: 0.825, lambdaR: 0.975}
            additionalProperties:
              type: object
              required: [cut, angle, p, lambda0, lambdaR]
              additionalProperties: false
              properties:
                cut: {enum: [linear, spiral]}
                angle: {type: number, exclusiveMinimum: 0, maximum: 360}
                p: {type: number, exclusiveMinimum: 0}
                lambda0: {type: number, exclusiveMinimum: 0}
                lambdaR: {type: number, exclusiveMinimum: 0}
        additionalProperties: false
      overhead:
        type: object
        default: {}
        properties:
          repeats: {type: integer, default: 5}
          points_per_surface: {type: integer, default: 500}
          dry_run_jobs: {type: integer, minimum: 0, default: 4000, description: 'also time the dry run of a sweep
              of this many relaxations (0: no)'}
          dry_run_repeats: {type: integer, minimum: 1, default: 3, description: 'calls of that dry run (and of
              Snakemake alone on as many jobs); the target is checked on their median'}
        additionalProperties: false
      cost:
        type: object
        default: {}
        properties:
          tsv_dir: {type: string, default: results/benchmarks/jobs}
          cores: {type: integer, default: 2}
        additionalProperties: false
      targets:
        type: object
        default: {}
        properties:
          speedup_vs_overdamped: {type: number, default: 100.0}
          default_solve_s: {type: number, default: 1.0}
          solve_50k_s: {type: number, default: 30.0}
          study_s: {type: number, default: 900.0}
          job_overhead_s: {type: number, default: 0.3, description: 'median wall time of a relaxation job outside
              its solver (warm worker)'}
          dry_run_s: {type: number, default: 10.0, description: 'wall time of snakemake -n of the overhead dry-run
              sweep (overhead.dry_run_jobs relaxations)'}
          study_floor_ratio: {type: number, default: 1.5, description: '(measured study wall - other jobs'' own
              time) / solve floor, from bench_study_wall'}
        additionalProperties: false
      problems:
        type: object
        default:
          example: {cut: linear, angle: 30.0, p: 1.0, lambda0: 0.825, lambdaR: 0.975}
          extensile: {cut: linear, angle: 30.0, p: 1.0, lambda0: 1.15, lambdaR: 1.05}
          large_cut: {cut: linear, angle: 180.0, p: 2.0, lambda0: 0.875, lambdaR: 0.95}
        additionalProperties:
          type: object
          required: [cut, angle, p, lambda0, lambdaR]
