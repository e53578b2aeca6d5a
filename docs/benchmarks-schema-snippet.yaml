# For the schema's owner: the benchmarks section with umbrella.bench.DEFAULTS as schema defaults
# (generated from DEFAULTS; merge into workflow/schemas/config.schema.yaml, then drop DEFAULTS and this file).
benchmarks:
  description: settings of the `benchmarks` target (not part of `all`)
  type: object
  additionalProperties: false
  default: {}
  properties:
    accuracy:
      type: object
      default: {}
      properties:
        points_per_surface: {type: [integer, 'null'], minimum: 100, default: null}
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
            fire:
              type: object
              default: {}
              properties:
                force_tol: {type: number, default: 1.0e-06}
                cpu_s: {type: number, default: 60.0}
                record_every: {type: integer, default: 50}
                repeats: {type: integer, default: 2}
            euler:
              type: object
              default: {}
              properties:
                force_tol: {type: number, default: 1.0e-06}
                cpu_s: {type: number, default: 45.0}
                record_every: {type: integer, default: 2000}
                safety: {type: number, default: 1.9}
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
    scaling:
      type: object
      default: {}
      properties:
        problem: {type: string, default: example}
        points_per_surface:
          type: array
          default: [1000, 2000, 4000, 8000, 16000, 32000, 50000]
        fit_from: {type: integer, default: 2000}
    solve:
      type: object
      default: {}
      properties:
        force_tol: {type: number, default: 1.0e-06}
        repeats: {type: integer, default: 3}
        repeat_below: {type: integer, default: 4000}
        repeats_large: {type: integer, default: 2}
        cpu_cap_s: {type: number, default: 1500.0}
    overhead:
      type: object
      default: {}
      properties:
        repeats: {type: integer, default: 5}
        points_per_surface: {type: integer, default: 500}
    cost:
      type: object
      default: {}
      properties:
        tsv_dir: {type: string, default: results/benchmarks/jobs}
        cores: {type: integer, default: 2}
    targets:
      type: object
      default: {}
      properties:
        speedup_vs_overdamped: {type: number, default: 100.0}
        default_solve_s: {type: number, default: 1.0}
        solve_50k_s: {type: number, default: 60.0}
        study_s: {type: number, default: 900.0}
    problems:
      type: object
      default:
        example: {cut: linear, angle: 30.0, p: 1.0, lambda0: 0.825, lambdaR: 0.975}
        extensile: {cut: linear, angle: 30.0, p: 1.0, lambda0: 1.15, lambdaR: 1.05}
        large_cut: {cut: linear, angle: 180.0, p: 2.0, lambda0: 0.875, lambdaR: 0.95}
      additionalProperties:
        type: object
        required: [cut, angle, p, lambda0, lambdaR]

