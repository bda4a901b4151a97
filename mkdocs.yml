# The user's guide: `make docs` builds it into site/ (mkdocs build --strict: a broken link,
# a missing page or an API object that does not resolve fails the build, and CI runs it).
site_name: lwh
site_description: Deep RL for autonomous UAV navigation with sparse rewards (LwH), reproduced and extended
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_source: false
            show_root_heading: true
            heading_level: 2
            docstring_style: google
            docstring_options:
              # "obs_dim, act_dim: ..." documents two parameters in one entry (house style).
              warn_unknown_params: false
              warn_missing_types: false
# Generated tables (python -m analysis writes them beside the exports); the pages link them.
not_in_nav: |
  figures/**/*.md
  results/**/*.md
validation:
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
  nav:
    omitted_files: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Training: training.md
  - Tracking: tracking.md
  - Sweeps and clusters: sweeps.md
  - Tuning and PBT: tuning.md
  - Analysis and figures: analysis.md
  - Extending: extending.md
  - The simulator: simulator.md
  - Baselines: baselines.md
  - Deviations: deviations.md
  - Results: results.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Algorithms: api/algorithms.md
      - The simulator: api/envs.md
      - The helpers: api/priors.md
      - Tracking and analysis: api/tracking.md
