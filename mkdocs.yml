site_name: apc-bench
site_description: Wind-farm active power control on a fast simulator of a waked farm
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy, search.suggest]
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  results/
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            heading_level: 2
            merge_init_into_class: true
validation:
  links:
    anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The task:
      - The scored task: task.md
      - The suite: suite.md
      - Scenario format: scenarios.md
      - Results format: results.md
  - Environments: environments.md
  - Baselines: baselines.md
  - RL agents and training:
      - Training and the shipped agents: agents.md
      - Model files and checkpoints: model_format.md
  - Results: leaderboard.md
  - The ceiling: ceiling.md
  - Physics:
      - The physics: physics.md
      - The paper's results: paper.md
  - Speed:
      - Speed: speed.md
      - The measurement log: speed-log.md
  - Scale out: scale-out.md
  - Other RL libraries: clients.md
  - Sources: sources.md
  - Contributing: contributing.md
  - API reference:
      - Environments: api/envs.md
      - Evaluation and scoring: api/evaluation.md
      - Scenarios and signals: api/scenario.md
      - The physics core: api/core.md
      - Baselines and agents: api/baselines.md
