site_name: rotorlink
site_description: Control of a small helicopter over an emulated wireless link
docs_dir: docs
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
  - pymdownx.superfences
  - pymdownx.snippets:
      check_paths: true
validation:
  nav:
    omitted_files: info
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
# docs/results/*.md and docs/benchmark/*.md are generated tables included into pages, not pages of their own.
exclude_docs: |
  results/*.md
  benchmark/*.md
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Results: results.md
  - Using it:
      - Options: options.md
      - The wireless link: link.md
      - Plug-in parts: plugins.md
      - Studies: studies.md
      - Benchmark: benchmark.md
      - Logger, replay and analysis: logging.md
      - Live view: live-view.md
      - MAVLink (QGroundControl, autopilots): mavlink.md
      - Foxglove and Lichtblick: viewer.md
      - Python API: api.md
  - How it works:
      - The model: model.md
      - Control: control.md
      - Delay-aware compensation: rct-da.md
      - Iterative learning control: ilc.md
      - Delay compensation methods: delay-compensation.md
      - Disturbances: disturbances.md
      - Onboard baselines: baselines.md
      - Ground baselines and the ground's track: baselines-ground.md
      - The mesh: mesh.md
      - One schedule, two executors: schedule.md
      - Faults and failsafes: faults.md
      - Security: security.md
      - Performance: performance.md
      - Errors and exit codes: errors.md
      - Hung readers, watchdog, stale samples: reliability.md
  - Developers:
      - Conventions: conventions.md
      - Layout: layout.md
      - Tests: testing.md
