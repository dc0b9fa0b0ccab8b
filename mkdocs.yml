# The documentation site: `make docs` (mkdocs build --strict into site/).
# Pages are docs/*.md (plain Markdown, read the same on GitHub); the API reference is
# docs/api/*.md, generated from the Google-style docstrings by mkdocstrings.
site_name: aril
site_description: Active robot imitation learning on MuJoCo robots
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

# docs/hooks/ holds the build's own checks, not pages.
exclude_docs: |
  /hooks/

# Every broken link or anchor between pages is a warning, so the strict build fails on it.
validation:
  omitted_files: info   # a new committed report under docs/results/ need not be in the nav
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

hooks:
  # aril names in the pages and README.md that name nothing fail the strict build.
  - docs/hooks/aril_docs.py

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            # Sphinx roles (:class:`...`) become cross-references or code text; an aril
            # name in a docstring that names nothing is a warning (docs/hooks/aril_docs.py).
            extensions:
              - docs/hooks/aril_docs.py:SphinxRoles
            show_submodules: true
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_source: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            docstring_section_style: table
            heading_level: 2

nav:
  - Home: index.md
  - Using aril:
      - Quick start and install: install.md
      - Tasks: tasks.md
      - Command line: cli.md
      - Library: library.md
      - Add your own task: own-task.md
      - Your own robot: own-robot.md
      - robosuite: robosuite.md
      - aril serve: serve.md
  - Results:
      - How the results were made: results.md
      - Table 1: table1.md
      - Gamma sweep (Figure 2): gamma.md
      - Table 1 on Meta-World: metaworld.md
      - Gates and the benchmark: gates.md
      - Choosing a gate: gate-choice.md
      - Failure prediction: failure.md
      - Manual AL: manual-al.md
      - Design choices: validation.md
      - Committed reports:
          - Paper preset: results/paper/report.md
          - Paper preset, cold retrains: results/paper-cold/report.md
          - Meta-World, paper preset: results/metaworld/paper/report.md
          - The benchmark: results/benchmark/report.md
          - Gate choice: results/gate_choice/gate_choice.md
          - Gates, quick: results/gates-quick/report.md
          - Validation checks: results/validation/summary.md
          - Warm-start choice: results/validation/warm_choice/summary.md
  - Engineering:
      - Performance: performance.md
      - Same results on any machine: machines.md
  - API reference:
      - Overview: api/index.md
      - aril, settings, kernels: api/aril.md
      - aril.tasks: api/tasks.md
      - aril.envs: api/envs.md
      - aril.data: api/data.md
      - aril.learn: api/learn.md
      - aril.gate: api/gate.md
      - aril.loop: api/loop.md
      - aril.runner: api/runner.md
      - aril.experiments: api/experiments.md
      - aril.render: api/render.md
      - aril.serve: api/serve.md
      - aril.report: api/report.md
      - aril.bench: api/bench.md
      - aril.cli: api/cli.md
