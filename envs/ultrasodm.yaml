# One environment for every rule (`snakemake --sdm conda`): Python 3.11 plus this package and
# its pinned dependencies from pyproject.toml.
channels:
  - conda-forge
  - nodefaults
dependencies:
  - python=3.11
  - pip
  - pip:
      - -e ..
