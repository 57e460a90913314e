site_name: hdmpc
site_description: Hierarchical and distributed model predictive control of large-scale linear and nonlinear systems (Rust core)
docs_dir: docs
site_dir: site
strict: true
repo_name: hdmpc

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Plants and partitions: guide/plants.md
      - Controllers and the benchmark: guide/controllers.md
      - Faults: guide/faults.md
      - Large scale (hdmpc scale): guide/scale.md
      - Ray: guide/ray.md
      - Sets: guide/sets.md
      - DPC (four trucks): guide/dpc.md
  - Design choices: design-choices.md
  - Measurements:
      - Results and figures: measurements/index.md
      - benches/README.md: measurements/benches.md
  - API reference:
      - hdmpc: api/hdmpc.md
      - hdmpc.models: api/models.md
      - hdmpc.plants: api/plants.md
      - hdmpc.controllers: api/controllers.md
      - hdmpc.sets: api/sets.md
      - hdmpc.disturbance: api/disturbance.md
      - hdmpc.comm: api/comm.md
      - hdmpc.transport: api/transport.md
      - hdmpc.simulate: api/simulate.md

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.snippets:
      # One source: benches/README.md and the README's shared sections are included, not copied.
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: false
            show_root_full_path: true
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_if_no_docstring: true
            heading_level: 2
            filters: ["!^_[^_]", "!^__all__$"]
