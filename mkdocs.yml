# The documentation site: `mkdocs serve` to browse, `mkdocs build --strict` to check (CI, tests/test_docs.py).
# Needs the docs extra (pip install -e ".[docs]"; requirements/install.txt includes it).
site_name: SwingRL
site_description: MuJoCo benchmark and reference controller for cable-suspended hoisting
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are plain text / reST-flavoured, not Google or NumPy style: render them as they are,
            # so no section parser warns about them.
            docstring_style: null
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: true
            members_order: source
            filters: ["!^_"]   # public names only (no private or dunder members)
            heading_level: 2

validation:
  links:
    anchors: warn   # a link to a missing #heading fails the strict build too

# docs/results/ holds the committed results (md, json, jsonl, txt, png): built and copied as they are, linked from
# the pages, not in the navigation.
not_in_nav: |
  /results/**

nav:
  - Home: index.md
  - Benchmark: benchmark.md
  - The simulated rig: simulation.md
  - Training: training.md
  - A new method: new_method.md
  - Reproduce the paper: reproduce.md
  - Results: results.md
  - "Beyond the paper: L6 Storm": storm.md
  - The plate cameras: cameras.md
  - Speed: speed.md
  - The iiwa14 arm: arm.md
  - Running on your rig: rig.md
  - Architecture: architecture.md
  - API: api.md
