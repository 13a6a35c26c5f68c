# The documentation site: `mkdocs serve` to read it locally, `mkdocs build --strict` to check it
# (tests/test_docs.py builds it strictly, so a broken link or reference fails the suite).
site_name: mpqjax
site_description: MPQ(λ), MPPI blended with a learned Q-function, in pure JAX over MJX and C MuJoCo
repo_name: mpqjax
docs_dir: docs
strict: true
theme:
  name: material
  features: [navigation.sections, navigation.top, content.code.copy, search.highlight]
  palette:
    - scheme: default
      primary: indigo
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The algorithm: algorithm.md
  - Library guide: library.md
  - Command line: cli.md
  - The paper's experiments: experiments.md
  - Reproduction (verdicts): REPRODUCTION.md
  - Tasks: tasks.md
  - Physics backends and performance: performance.md
  - Many processes: processes.md
  - Playground: playground.md
  - Reliability: reliability.md
  - Environment variables: environment.md
  - Testing and contributing: testing.md
  - Changelog: CHANGELOG.md
  - API reference: api.md
# results/ (a symlink into the docs) holds run reports pages link to; they are pages, not
# chapters, so they are served without a place in the navigation.
not_in_nav: |
  /results/**/*.md
hooks:
  - docs/hooks.py
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
