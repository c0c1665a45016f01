# The documentation site: `make docs` builds it into site/ (`mkdocs serve` to browse it while writing).
# The key, preset and command-line pages are generated at build time (docs/hooks.py) from the schema's
# docstrings, the preset files and the argparse parsers; the results page from BENCHMARKS.md.
site_name: softac
site_description: Soft Actor-Critic and its baselines for continuous control, fast on a CPU
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks.py
hooks:
  - docs/hooks.py
extra_css:
  - stylesheets/extra.css
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Python API: python-api.md
  - Your own env: own-env.md
  - Tasks and learners: tasks-and-learners.md
  - Presets: presets.md
  - Config keys: keys.md
  - Command line: cli.md
  - Experiments and sweeps: experiments.md
  - Long runs and resuming: long-runs.md
  - Results:
      - Results: results.md
      - Measurement log (2026-12): notes/benchmarks-log-2026-12.md
  - API reference: api.md
  - Contributing: contributing.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
      # GitHub's anchors, so the links BENCHMARKS.md and README.md make (#parking-highway-env-parking-v0-sac--her)
      # work on the site too
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
