# The documentation site: `make docs` builds it into site/ with `mkdocs build --strict`, so
# any warning (a broken link or anchor, a page left out, a docstring mkdocstrings cannot
# read) fails the build. docs/hooks.py generates the home page (README.md), the scenario
# fields (scenario.md), the API reference (reference/) and the nav.
site_name: searchtrack
site_description: Cooperative search and tracking of a ground target by a team of UAVs.
docs_dir: docs
site_dir: site
theme:
  name: readthedocs
  navigation_depth: 3

# the build's own files, not pages or assets of the site
exclude_docs: |
  hooks.py
  __pycache__/

hooks:
  - docs/hooks.py

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - attr_list
  # $...$ and $$...$$ (docs/EQUATIONS.md) kept out of Markdown's way, typeset by MathJax
  - pymdownx.arithmatex:
      generic: true

extra_javascript:
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # the few docstrings with sections use NumPy's (Parameters / Returns, underlined)
            docstring_style: numpy
            extensions:
              - !relative $config_dir/docs/hooks.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_submodules: false
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            show_if_no_docstring: true
