# The documentation site: `make docs` generates the CLI reference and the benchmarks page, then runs
# `mkdocs build --strict` into site/ (no broken link, no missing page); `mkdocs serve` to browse.
site_name: equicycle
site_description: Design equivalent driving cycles from real fleet data.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - tools/griffe_sphinx_roles.py:SphinxRoles
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_symbol_type_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - How-to:
      - Source formats and profiles: formats.md
      - Orders, flows and the report: orders.md
      - Orchestration and production: orchestration.md
      - The rig, its link and the dyno: rig.md
      - The rig protocol: rig_protocol.md
      - "The trace band: one setting, one counter": tolerance-band.md
      - Scale-out: scale-out.md
      - Road grade: road-grade.md
      - Electrified vehicles: electrified.md
      - "Regulation-grade cycles: WLTC, phases, downscaling, bench exports": regulation.md
  - Explanation:
      - "Cycle quality: equivalent and good": quality.md
      - Studies: studies.md
      - Reproducing the dissertation: dissertation.md
      - "The reproduce page, row by row": reproduce.md
      - Method and conventions: method.md
      - Architecture: architecture.md
      - "Testing: what needs ../shared/data": testing.md
  - Reference:
      - CLI: cli.md
      - Bad input: input-checks.md
      - "Bounds on every input": bad-input.md
      - Benchmarks: benchmarks.md
      - "API: core": api/core.md
      - "API: stages": api/stages.md
      - "API: studies": api/studies.md
      - "API: reproduce": api/reproduce.md
