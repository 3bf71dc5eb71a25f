# The documentation site: pip install -e '.[docs]' && mkdocs serve
# (CI builds it with --strict: a broken link or a docstring warning fails the build).
site_name: hil
site_description: "Hardware-in-the-loop bridge: ANNEFTCS fault-tolerant control over SocketCAN, with MCAP logging"
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Overview: index.md
  - Set up: setup.md
  - The controllers: controllers.md
  - From model to firmware: firmware.md
  - Results: results.md
  - The HIL bridge:
      - Buses and frames: buses.md
      - Build a controller for the hil rig: ecu.md
      - Hostile bus, modes, safety: hostile-bus.md
      - MAVLink: mavlink.md
  - Diagnose a run: diagnose.md
  - Watch a run live: live.md
  - Scenario files: scenarios.md
  - Campaigns:
      - hil test, hil sweep, ablation: campaigns.md
      - Ablation tables: ablation.md
  - Test with pytest: pytest.md
  - Performance: performance.md
  - Development: development.md
  - Architecture: architecture.md
  - API: api.md

# Broken links and anchors between pages are warnings, so --strict fails on them.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight:
      anchor_linenums: false
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
