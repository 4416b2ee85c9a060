site_name: jaxmpc
site_description: Robust tube-based, delay-free model predictive control in JAX
repo_name: jaxmpc
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    - scheme: default

# Not a page: the build hook.
exclude_docs: |
  /_hooks.py

hooks:
  - docs/_hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      # Snippet paths are relative to this file's folder (the repository root), whatever the
      # working directory of `mkdocs build -f path/mkdocs.yml`.
      base_path: [!relative $config_dir]
      check_paths: true

plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include: ["notebooks/*.ipynb"]
      include_source: true
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: google
            show_root_heading: true
            show_root_full_path: false
            show_root_members_full_path: false
            show_symbol_type_heading: true
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            line_length: 88
            show_source: false
            show_bases: false
            members_order: source
            heading_level: 3
            merge_init_into_class: true
            filters: ["!^_"]

nav:
  - Getting started:
      - The two commands: index.md
      - "Demo: seed 0": results/metrics.md
      - "Demo: 20 seeds": results/seeds.md
      - "Demo: Table I": results/table_one.md
  - The method: method.md
  - Bring your own model: own_model.md
  - Validation:
      - The tube validation: validation.md
      - "Notebook: tube validation": notebooks/tube_validation.ipynb
  - Differentiable MPC and tuning: differentiable.md
  - Reliability and statuses: reliability.md
  - GPUs and several devices:
      - Several devices: distributed.md
      - The MuJoCo/MJX plant: mjx_plant.md
      - MJX experiments: mjx_results.md
  - Benchmarks:
      - Overview: benchmarks/index.md
      - QP: benchmarks/qp.md
      - Hard QP instances: benchmarks/qp_hard.md
      - XLA per-kernel floor: benchmarks/xla_floor.md
      - Two forms on the CPU: benchmarks/cpu_forms.md
      - Two forms on a GPU: benchmarks/gpu_forms.md
      - CPU benchmark: benchmarks/bench-cpu-quick.md
      - GPU benchmark (float32): benchmarks/bench-gpu-f32-quick.md
      - Batched OCP 2: benchmarks/gpu_qp-cpu.md
      - Gradients: benchmarks/gradients.md
      - MJX batches: benchmarks/mjx_batch.md
      - MJX closed loops: benchmarks/mjx_results.md
      - Constraint Monte Carlo: benchmarks/montecarlo-gpu.md
  - API reference:
      - jaxmpc: api/index.md
      - jaxmpc.solvers: api/solvers.md
      - jaxmpc.control: api/control.md
      - jaxmpc.arm: api/arm.md
      - jaxmpc.plants: api/plants.md
      - jaxmpc.experiments: api/experiments.md
      - jaxmpc.report: api/report.md
      - jaxmpc.validation: api/validation.md
