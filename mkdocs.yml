# The documentation site: `pip install -e '.[docs]'`, then `mkdocs serve` or
# `mkdocs build --strict` (CI: a broken link or a missing page fails the build).
# The reference pages (CLI, configuration, metrics, model cards) and reports/
# are generated from the code while the site builds: tools/mkdocs_hooks.py.
site_name: can-gateway
site_description: Y-cycle phase recognition and regeneration commands for a wheel loader's CAN bus
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  # No web fonts from Google: the site works offline (an edge box, a lab without internet).
  font: false
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - search.suggest
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: blue grey
      accent: amber

plugins:
  - search

hooks:
  - tools/mkdocs_hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite

validation:
  nav:
    omitted_files: info
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Integrating your machine: integrating.md
  - On a J1939 network: j1939.md
  - Running as a service:
      - The service on an edge box: service.md
      - Configuration reference: reference/configuration.md
      - Metrics reference: reference/metrics.md
  - Replay and fleet analysis: replay.md
  - Y cycles and event scores: cycles.md
  - The models:
      - Overview, training and the study: models/index.md
      - Model cards: models/cards.md
      - Phase supervisor: models/supervisor.md
      - Simulator: models/simulator.md
      - "Report: experiment matrix": reports/matrix.md
      - "Report: leave-domains-out study": reports/domains.md
      - "Report: study runs replayed as logs": reports/domains_replay.md
      - "Report: default model replayed as logs": reports/domains_replay_default.md
      - "Report: crdnn_stream leave-domains-out": reports/domains_crdnn_stream.md
      - "Report: windowed vs streaming": reports/domains_compare.md
      - "Report: input-envelope guard on the documented population": reports/guard_population.md
      - "Report: the same, confirmation draw": reports/guard_population_confirm.md
  - Regeneration: regeneration.md
  - Safety and reliability: safety.md
  - Performance: performance.md
  - Performance history: performance-history.md
  - Design: design.md
  - Testing and CI: testing.md
  - CLI reference: reference/cli.md
