# Conda route to the same environment, for `snakemake --sdm conda` (e.g. on a cluster without the
# project's .venv). Conda provides Python 3.11 only; alter.post-deploy.sh installs environment.lock
# with hashes (as `make setup` does) and the package itself.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
