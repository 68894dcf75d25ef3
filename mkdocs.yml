site_name: riskdr
site_description: Risk-aware domain randomization for sampling-based predictive control (JAX + MuJoCo MJX)
docs_dir: docs
strict: true
validation:
  anchors: warn     # broken #anchors fail the strict build too

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py   # generates reference/configuration.md and reference/cli.md at build time

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [., plugins, tasks]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            filters: ["!^_"]
            heading_level: 2

exclude_docs: |
  hooks.py

nav:
  - Home: index.md
  - Quickstart: quickstart.md
  - Concepts:
      - Algorithm 1, R = 0 and the seed tree: concepts.md
      - Risk operators: risk.md
      - SPC algorithms and weights: algorithms.md
      - Domain randomization rules: dr.md
  - The Push-T study:
      - Task and domain randomization: pusht.md
      - Running a study and reading its figures: study.md
      - The study report and the live viewer: report.md
      - "Scale-out: Ray and local devices": scale-out.md
  - More tasks:
      - "Pivot: tip a box over a step": tasks/pivot.md
      - "Cube rotation in a three-fingered hand": tasks/cube_rotate.md
  - Running riskdr on a robot: robot.md
  - Tutorials:
      - Write a risk operator plugin: tutorials/risk-plugin.md
      - Write an SPC algorithm plugin: tutorials/spc-plugin.md
      - Add a task with its own domain sampler: tutorials/new-task.md
      - Your robot in ten minutes (a task from an MJCF file): tutorials/your-robot.md
      - Use riskdr as a library: tutorials/library.md
  - Reference:
      - Configuration: reference/configuration.md
      - CLI: reference/cli.md
      - API (core): reference/api/core.md
      - API (planning and episodes): reference/api/planning.md
      - API (experiments): reference/api/experiments.md
      - API (built-in plugins): reference/api/plugins.md
  - Performance: performance.md
  - Results (dated):
      - December 2026: results-2026-12.md
      - "2026-12-24: beyond the paper": results/2026-12-24-beyond-the-paper.md
