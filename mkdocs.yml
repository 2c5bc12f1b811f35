site_name: paradyn-jax
site_description: Differentiable 6-DOF parachute dynamics with the full Kirchhoff added-mass tensor (Eaton, AIAA 82-4113), in JAX
docs_dir: docs
site_dir: build/site
strict: true
hooks:
  - docs/hooks.py
exclude_docs: |
  *.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false              # system fonts: viewing the site needs no font download
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_roles.py:SphinxRoles
            docstring_style: google
            docstring_options:
              warn_missing_types: false
              returns_multiple_items: false
              returns_named_value: false
            filters: ["!^_"]          # no private or special names (__init__ is merged)
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: true

# The equations (pymdownx.arithmatex, generic mode) are typeset in the browser by MathJax; the
# build itself downloads nothing.
extra_css:
  - stylesheets/extra.css
extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

# docs/hooks.py completes this navigation at build time: a page of docs/ that it does not
# name yet is added under "Guides" with its first heading as title, and every examples/*.py
# script gets a page under "Examples". So a new page or example never fails the strict build
# as omitted.
nav:
  - Home: index.md
  - Guides:
      - Fitting added mass to a drop test: guides/fit-drop-test.md
      - Logger data in: logger-import.md
      - A sweep study: guides/sweep-study.md
      - Sweeps on a cluster: cluster.md
      - A gradient-based stability study: guides/stability-study.md
      - Stability maps: stability-maps.md
      - Forward-mode derivatives: forward-mode.md
  - Examples:
      - examples.md
  - Reference:
      - Command lines: cli.md
      - File formats: formats.md
      - Drop-test files: droptest.md
      - The model: model.md
      - Public interface: interface.md
      - API:
          - paradyn_jax: api/paradyn_jax.md
          - paradyn_jax.stability: api/stability.md
          - paradyn_jax.batch: api/batch.md
          - Modules of paradyn_jax: api/modules.md
          - fit: api/fit.md
  - Benchmark history: benchmark-history.md
