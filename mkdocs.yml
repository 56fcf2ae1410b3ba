site_name: rfwm
site_description: Structured RF representations, wireless world models and communication-aware remote robot control
repo_url: ""
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # Static analysis only (griffe reads the sources): building the docs imports
          # nothing, so no numba compilation, no torch, no Sionna.
          paths: [.]
          options:
            allow_inspection: false
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Overview: index.md
  - Installation: installation.md
  - Command reference: cli.md
  - Guide:
      - Representations: representations.md
      - Reading CSI captures: capture.md
      - Channel and scene: channel.md
      - Your own scene: scenes.md
      - Robot world: robot.md
      - C-JEPA: cjepa.md
      - W-JEPA: wjepa.md
      - Closed loop and scheduling: closed-loop.md
      - What the wireless side buys: schedule-study.md
      - 5G NR link layer: link.md
      - Scenarios E1-E8: scenarios.md
      - Resilience (E7, E8): resilience.md
      - Baselines: baselines.md
      - Sweeps and reports: sweeps.md
      - Errors and interrupts: errors.md
  - Benchmarks: benchmarks.md
  - Benchmark results: results.md
  - Reproducibility and caching: reproducibility.md
  - Development: development.md
  - API reference:
      - rfwm: api/rfwm.md
      - rfwm.representations: api/representations.md
      - rfwm.infra: api/infra.md
      - rfwm.link: api/link.md
      - rfwm.cjepa: api/cjepa.md
      - rfwm.wjepa: api/wjepa.md
      - rfwm.resilience: api/resilience.md
      - rfwm.baselines: api/baselines.md
      - rfwm.experiments: api/experiments.md
      - rfwm.sim_bridge: api/sim_bridge.md
