# The documentation site: `make docs` (mkdocs build --strict into site/, ignored by git).
# Pages are the Markdown files of docs/; the results pages include the generated tables of
# results/v1/tables/ (pymdownx.snippets, base path: the repository root) and never copy them.
site_name: SeqGrasp + MoDex
site_description: Sequential multi-object dexterous grasping in MuJoCo, and the MoDex policy zoo
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - toc.integrate
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

# scripts/mkdocs_hooks.py: stops the build, naming each file, when a generated results file
# that a page includes is missing, and puts the results plots into the site.
extra_css:
  - stylesheets/extra.css

hooks:
  - scripts/mkdocs_hooks.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.tabbed:
      alternate_style: true
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            # scripts/griffe_sphinx_roles.py: the docstrings' Sphinx roles as code spans
            extensions:
              - scripts/griffe_sphinx_roles.py:SphinxRoles
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            heading_level: 3

nav:
  - Home: index.md
  - Getting started: getting_started.md
  - Environment reference: env.md
  - Dataset card: dataset.md
  - Methods:
      - The expert: methods/expert.md
      - MoDex-BC: methods/modex_bc.md
      - MoDex: methods/modex.md
      - BC-RNN: methods/bc_rnn.md
      - PPO: methods/ppo.md
      - SeqDiffuser: methods/seqdiffuser.md
  - Your own policy: policies.md
  - Results:
      - Tables: results.md
      - The MoDex sequence video: assets/sequence_modex.md
  - Beyond the paper: beyond_paper.md
  - Speed and soak: performance.md
  - Reproduction notes: reproduction.md
  - Design decisions: design.md
  - Changelog: changelog.md
