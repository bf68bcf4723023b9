# The documentation site: `make docs` builds it into site/ with --strict (a warning fails it).
# The tutorials (docs/tutorials/*.md, Jupytext Markdown notebooks) are executed during the build
# by docs/_hooks/tutorials.py; a tutorial whose cell raises fails the build.
site_name: rimless
site_description: A Python toolkit for limit-cycle walking research
copyright: MIT license
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  _hooks/
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

hooks:
  - docs/_hooks/tutorials.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - mkdocs-click

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorials:
      - One walk and its figures: tutorials/01-walk.md
      - A sweep with confidence intervals: tutorials/02-sweep.md
      - Limit cycle, multipliers and basin: tutorials/03-limit-cycle.md
      - MFPT and the efficiency-robustness trade: tutorials/04-mfpt.md
      - Bring your own walker: tutorials/05-your-walker.md
      - Training a policy in the Gymnasium env: tutorials/06-policy.md
  - The paper reproduced: reproduction.md
  - Concepts:
      - The model: model.md
      - Architecture: architecture.md
      - Every path runs the settings it is given: contracts.md
      - Speed: performance.md
  - Guides:
      - Stability of the gaits: stability.md
      - Energy-optimal gaits: optimal-gait.md
      - Environments: environments.md
      - Rough ground in 2D: rough-ground.md
      - NMPC through impacts: nmpc-hybrid.md
      - NMPC bounds and shooting: nmpc-bounds-and-shooting.md
      - Robots: robots.md
      - The controller service protocol: protocol.md
  - Reference:
      - Command line: reference/cli.md
      - Python API:
          - reference/api/index.md
          - rimless.params: reference/api/params.md
          - rimless.model: reference/api/model.md
          - rimless.hybrid: reference/api/hybrid.md
          - rimless.sim: reference/api/sim.md
          - rimless.control: reference/api/control.md
          - rimless.metrics: reference/api/metrics.md
          - rimless.native: reference/api/native.md
          - rimless.sim3d: reference/api/sim3d.md
          - rimless.experiments: reference/api/experiments.md
          - rimless.gait: reference/api/gait.md
          - rimless.optimal: reference/api/optimal.md
          - rimless.envs: reference/api/envs.md
          - rimless.server: reference/api/server.md
          - rimless.viz: reference/api/viz.md
  - Paper notes: paper-notes.md
  - Gallery: gallery.md
  - Changelog: changelog.md
  - Citing: citation.md
