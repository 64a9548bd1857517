# The manual of pgnn-casadi: `pip install -e ".[docs]" && mkdocs build --strict` (or `mkdocs serve`).
site_name: pgnn-casadi
site_description: >-
  Physics-guided neural-network feedforward for hydraulic force control: CasADi model, identification,
  PGNN training, closed loop and PLC code generation.
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _tools/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      toggle: { icon: material/brightness-7, name: dark mode }
    - scheme: slate
      toggle: { icon: material/brightness-4, name: light mode }

hooks:
  - docs/_tools/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocs-jupyter:
      execute: false  # committed without outputs; tests/test_notebooks.py executes them
      include: ["notebooks/*.ipynb"]
      include_source: true
      cache: false  # no .cache/ in the working directory; four small notebooks convert quickly
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]  # relative to this file
          options:
            docstring_style: numpy
            extensions:
              - !relative $config_dir/docs/_tools/sphinx_roles.py
            heading_level: 2
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_if_no_docstring: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            merge_init_into_class: true
            members_order: alphabetical
            filters: ["!^_", "^__version__$", "^__call__$"]  # private names hidden; these two are API

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Architecture: architecture.md
  - The plant model: plant-model.md
  - Guides:
      - Simulation: guides/simulation.md
      - Identification: guides/identification.md
      - Reduced model and inverse: guides/reduced-model.md
      - The feedforward value: guides/feedforward.md
      - Learning the feedforward: guides/learning.md
      - Closed loop: guides/closed-loop.md
      - The mill's entrance cycle: guides/mill-cycle.md
      - PLC code: guides/plc-code.md
      - Reproducing the paper: guides/reproduce.md
  - File formats:
      - formats/index.md
      - Parameter file: formats/parameter-file.md
      - Valve table: formats/valve-table.md
      - Experiment log: formats/experiment-log.md
      - Identification job: formats/identification-job.md
      - Identification results: formats/identification-results.md
      - Training data: formats/training-data.md
      - Model directory: formats/model-directory.md
      - Closed-loop run: formats/closed-loop-run.md
      - Mill-cycle table: formats/mill-cycle-table.md
      - Export directory: formats/export-directory.md
  - Notebooks:
      - notebooks/01_identification.ipynb
      - notebooks/02_reduced_model_and_inverse.ipynb
      - notebooks/03_training.ipynb
      - notebooks/04_closed_loop_and_plc_export.ipynb
  - Limits: limits.md
  - Benchmarks: benchmarks.md
  - Results of the committed run: results/REPORT.md
  - Reference:
      - CLI: reference/cli.md
      - API:
          - reference/api/index.md
          - pgnn_casadi: reference/api/pgnn_casadi.md
          - plant: reference/api/plant.md
          - sim: reference/api/sim.md
          - identify: reference/api/identify.md
          - reduce: reference/api/reduce.md
          - feedforward: reference/api/feedforward.md
          - learn: reference/api/learn.md
          - closed_loop: reference/api/closed_loop.md
          - codegen: reference/api/codegen.md
          - plots: reference/api/plots.md
          - pipeline: reference/api/pipeline.md
          - cli: reference/api/cli.md
          - errors: reference/api/errors.md
          - files: reference/api/files.md
