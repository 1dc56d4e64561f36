# The documentation site: the docs/ pages and an API reference from the docstrings.
# Build: mkdocs build --strict (warnings are errors; .ci/run does this). Serve: mkdocs serve.
site_name: supply_env
site_description: Heterogeneous supply-constrained multi-robot coverage as a reinforcement-learning environment
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    scheme: default
    primary: teal
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              # untyped array arguments (array-likes) are documented in words, not annotations
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            filters: ["!^_"]
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
nav:
  - Home: index.md
  - Guides:
      - Use it from your RL library: clients.md
      - The vector env: vector_env.md
      - Scenarios from files: scenario_files.md
      - Delivery: delivery.md
      - Training: training.md
      - Training on Ray: ray.md
      - BenchMARL: benchmarl.md
  - The maths:
      - Equations: maths.md
      - Accuracy: accuracy.md
      - Large arenas: large_arenas.md
  - Results:
      - Reproduction of the paper: reproduction.md
      - Performance: performance.md
      - Reliability: reliability.md
  - Development: development.md
  - API reference:
      - supply_env: api/package.md
      - Scenarios: api/scenario.md
      - Coverage maths: api/coverage.md
      - Controllers and simulation: api/control.md
      - Environments: api/envs.md
      - Policies: api/policies.md
