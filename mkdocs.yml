site_name: jadrc
site_description: Differentiable, vectorized active disturbance rejection control (ADRC) in JAX
docs_dir: docs
site_dir: site
copyright: MIT license

theme:
  name: material
  font: false            # no web fonts: the site builds and reads offline
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]   # the notebooks only (docs/ holds scripts too)
      execute: false         # rendered from their committed outputs
      include_source: true
      cache: false
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
            filters: ["!^_"]

hooks:
  - docs/hooks.py

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

validation:             # with --strict each of these fails the build
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

exclude_docs: |
  *.py

nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - Quickstart: tutorials/quickstart.ipynb
      - Robust auto-tuning: tutorials/autotune.ipynb
      - Robustness sweeps: tutorials/robustness.ipynb
      - From a step test to C: tutorials/step_to_c.ipynb
      - Distillation column (MIMO): tutorials/distillation.ipynb
      - Nonlinear CSTR: tutorials/cstr.ipynb
      - MEMS gyroscope: tutorials/mems.ipynb
      - Theory against simulation: tutorials/theory.ipynb
  - How-to guides:
      - From a step test to C firmware: how-to/step-to-c.md
      - Robust tuning with constraints and scenarios: how-to/robust-tuning.md
      - Tuning and sweeping from Python: how-to/python.md
      - Sweeps and stability maps: how-to/sweeps.md
      - A sweep over several hosts: how-to/distributed-sweep.md
      - MIMO loops (DDC): how-to/mimo.md
      - Gain scheduling: how-to/gain-scheduling.md
      - The MEMS gyroscope: how-to/mems.md
      - "MEMS: the six runs": mems/metrics.md
  - Reference:
      - Spec format: reference/spec.md
      - Spec keys: reference/spec-keys.md
      - Command line: reference/cli.md
      - Output files: reference/outputs.md
      - The library: reference/library.md
      - Python API: reference/api.md
  - Explanation:
      - ADRC and the dissertation: explanation/theory.md
      - Architecture: ARCHITECTURE.md
  - Benchmarks: benchmarks.md
  - Development: development.md
  - Changelog: changelog.md
