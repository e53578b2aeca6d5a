"""Numerical core, no physics: compiled kernels, the multifrontal Cholesky, linear algebra,
the solvers (implicit-flow Newton, overdamped flow) and the baselines they are measured against.
Imports nothing else of umbrella."""
