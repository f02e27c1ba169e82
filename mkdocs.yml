site_name: limbmodel
site_description: The F_R-SUCr-S upper-limb model (Chiou et al., J. CSME 2018) on Pinocchio
docs_dir: docs
strict: true
exclude_docs: |
  _hooks/
hooks:
  - docs/_hooks/tables.py
  - docs/_hooks/roles.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]
            heading_level: 2
validation:
  nav:
    omitted_files: info
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Installing: install.md
  - User guide:
      - Trials: guide/trials.md
      - Hostile and unusual inputs: inputs.md
      - Signal conditioning (noise, spikes, gaps): conditioning.md
      - Subjects: guide/subjects.md
      - Command line: guide/cli.md
      - Results and statuses: guide/results.md
      - Output folders and their safety: output-folders.md
      - Figures and report: guide/report.md
      - Singularities and conditioning: guide/singularities.md
      - Dynamics: guide/dynamics.md
      - The bounded load-sharing QP: qp.md
      - Muscles and joint contact forces: muscles.md
      - Many trials and clusters: guide/many-trials.md
      - Batch runs in detail: batch.md
      - Threads: threads.md
      - OpenSim: guide/opensim.md
      - The viewer: guide/viewer.md
      - Python API: guide/python.md
  - Conventions: conventions.md
  - Validation: validation.md
  - Performance: performance.md
  - Changelog: changelog.md
  - API reference:
      - Overview: api/index.md
      - Analyses: api/analyses.md
      - Signal conditioning: api/signal.md
      - Muscles: api/muscles.md
      - Model and subjects: api/model.md
      - Files: api/io.md
      - Batch: api/batch.md
      - Figures and report: api/report.md
      - Statuses and errors: api/errors.md
