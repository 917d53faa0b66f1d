# The documentation site: `mkdocs build --strict` (tests/test_docs.py builds it in CI).
# Run from the checkout's root: the snippets (README sections, the tutorial's file) are
# included by paths relative to it.
site_name: softarm-cosim
site_description: A soft robotic arm and its controllers as FMI 2.0 co-simulation FMUs
docs_dir: docs
site_dir: site
strict: true
# the hook is code, not a page
exclude_docs: |
  hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
hooks:
  # generates fmus.md from the built FMUs and adds the studies' figures (docs/hooks.py)
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [., components]
          options:
            docstring_style: google
            # the docstrings give types and units in prose ("gamma: adaptation gain ...")
            docstring_options:
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
nav:
  - Home: index.md
  - Quick start: quickstart.md
  - The model: model.md
  - FMU reference: fmus.md
  - Using the FMUs in other tools: hosts.md
  - The master and SSP: master.md
  - The studies and claims: studies.md
  - Arms of several sections: sections.md
  - Stability: stability.md
  - Robustness campaigns: campaigns.md
  - Performance: performance.md
  - Extending:
      - Adding a controller: tutorial/new-controller.md
  - API reference: api.md
