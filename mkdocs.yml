site_name: fittsctl
site_description: Stochastic optimal control of a muscle-driven arm and the Fitts' law speed-accuracy trade-off
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - The science: MODEL.md
  - Your own models: MODELS.md
  - Reproduction report: REPRODUCTION.md
  - Using fittsctl: USAGE.md
  - Command line: CLI.md
  - Configuration: CONFIG.md
  - Run folder format: FORMAT.md
  - Python API: PYTHON.md
  - API reference: API.md
  - Cluster use: CLUSTER.md
  - Performance: PERFORMANCE.md
  - Development: DEVELOPMENT.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            heading_level: 2
