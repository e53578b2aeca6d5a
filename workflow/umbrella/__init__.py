"""umbrella: spring-lattice model of wound closure in the Clytia umbrella.

The science as plain functions: geometry (surfaces of revolution), mesh
(sampling, triangulation, cuts, cross-connections), strain (pre-strain tensor
field and spring rest lengths), energy (pure energy/gradient/Hessian terms),
solvers (overdamped flow and the implicit-flow Newton solver), metrics
(closure angle, distances, height, radii), tables (column contract), fit
(closure law) and plots.  Modules import only what they need: a relaxation
imports numpy, scipy and pyarrow, never open3d or matplotlib.
"""

__version__ = "0.1.0"
