# `dagster dev` (run from the repository root) loads the single Definitions from assets/definitions.py.
load_from:
  - python_module:
      module_name: assets.definitions
      attribute: defs
      working_directory: .
