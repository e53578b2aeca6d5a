# Used only with `--sdm conda`; the supported install is pip (environment.txt).
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../environment.txt
