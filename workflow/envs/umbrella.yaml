# For `snakemake --lint` only (it asks every rule for a conda: or container: env).
# It does not install the umbrella package, so the Snakefile refuses `--sdm conda`;
# the supported install is setup.sh (pip, environment.txt).
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../environment.txt
