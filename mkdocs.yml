# The documentation site: `make docs` (or `.venv/bin/python -m mkdocs build --strict`) builds it into
# build/site; `.venv/bin/python -m mkdocs serve` serves it with live reload. Pages include the
# committed result files (results/*.md, generated/appendix_a_check.md) through pymdownx.snippets,
# so the numbers on the site are the ones the last run wrote; docs/hooks.py adds the figures.
site_name: bipedsym
site_description: "Planar five-link (7-DOF) biped: symbolic derivation, simulation on rough ground, neural surrogates, optimal control"
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: readthedocs
  navigation_depth: 3
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Overview: index.md
  - The model: model.md
  - Appendix A cross-check: appendix-a.md
  - Simulation on uneven ground: simulation.md
  - Walking controller and data set: walking.md
  - Sweeps on a cluster: cluster.md
  - The networks: networks.md
  - State models: state-models.md
  - The neural simulator: neural-simulator.md
  - Optimal control: ocp.md
  - Using the model in other tools: export.md
  - Settings and the command line: settings.md
  - The native layer: native.md
  - Performance: performance.md
  - Reliability and reproducibility: reliability.md
  - Changes: changes.md
  - API reference:
      - bipedsym: api/index.md
      - model:
          - bipedsym.model.params: api/bipedsym.model.params.md
          - bipedsym.model.equations: api/bipedsym.model.equations.md
          - bipedsym.model.backends: api/bipedsym.model.backends.md
          - bipedsym.model.identify: api/bipedsym.model.identify.md
      - simulation:
          - bipedsym.sim.ground: api/bipedsym.sim.ground.md
          - bipedsym.sim.run: api/bipedsym.sim.run.md
          - bipedsym.sim.command: api/bipedsym.sim.command.md
          - bipedsym.sim.integrators: api/bipedsym.sim.integrators.md
      - control:
          - bipedsym.control.walking: api/bipedsym.control.walking.md
          - bipedsym.control.tracking: api/bipedsym.control.tracking.md
          - bipedsym.control.compiled_walking: api/bipedsym.control.compiled_walking.md
      - learning:
          - bipedsym.learn.lm: api/bipedsym.learn.lm.md
          - bipedsym.learn.networks: api/bipedsym.learn.networks.md
          - bipedsym.learn.mlp_kernel: api/bipedsym.learn.mlp_kernel.md
          - bipedsym.learn.surrogate: api/bipedsym.learn.surrogate.md
          - bipedsym.learn.features: api/bipedsym.learn.features.md
          - bipedsym.learn.fused: api/bipedsym.learn.fused.md
          - bipedsym.learn.training: api/bipedsym.learn.training.md
          - bipedsym.learn.folders: api/bipedsym.learn.folders.md
          - bipedsym.learn.state_model: api/bipedsym.learn.state_model.md
          - bipedsym.learn.state_model_loop: api/bipedsym.learn.state_model_loop.md
          - bipedsym.learn.rollout_model: api/bipedsym.learn.rollout_model.md
          - bipedsym.learn.rollout_kernel: api/bipedsym.learn.rollout_kernel.md
          - bipedsym.learn.evaluation: api/bipedsym.learn.evaluation.md
          - bipedsym.learn.neural_sim: api/bipedsym.learn.neural_sim.md
          - bipedsym.learn.neural_data: api/bipedsym.learn.neural_data.md
          - bipedsym.learn.neural_training: api/bipedsym.learn.neural_training.md
      - optimal control:
          - bipedsym.ocp.gait: api/bipedsym.ocp.gait.md
      - pipeline:
          - bipedsym.pipeline.dataset: api/bipedsym.pipeline.dataset.md
          - bipedsym.pipeline.train: api/bipedsym.pipeline.train.md
          - bipedsym.pipeline.model_figures: api/bipedsym.pipeline.model_figures.md
          - bipedsym.pipeline.export: api/bipedsym.pipeline.export.md
          - bipedsym.pipeline.onnx_graph: api/bipedsym.pipeline.onnx_graph.md
          - bipedsym.pipeline.neural: api/bipedsym.pipeline.neural.md
          - bipedsym.pipeline.neural_settings: api/bipedsym.pipeline.neural_settings.md
          - bipedsym.pipeline.neural_design: api/bipedsym.pipeline.neural_design.md
          - bipedsym.pipeline.neural_finetune: api/bipedsym.pipeline.neural_finetune.md
      - environments:
          - bipedsym.envs: api/bipedsym.envs.md
      - compiled code:
          - bipedsym.cbuild: api/bipedsym.cbuild.md
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            members_order: source
            show_root_heading: true
            heading_level: 1
markdown_extensions:
  - admonition
  - def_list
  - tables
  - pymdownx.superfences
  - toc:
      permalink: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
