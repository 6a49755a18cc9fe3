# The documentation site: the README's pages and an API reference built from the docstrings.
# tests/test_docs.py builds it with `mkdocs build --strict`, so a broken reference (a renamed or
# removed name, a missing include) fails the tests; `mkdocs serve` shows it locally.
site_name: jaxgait
site_description: Statistical human-gait synthesis with trajectory hidden semi-Markov models, in JAX
docs_dir: docs
strict: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Architecture: architecture.md
  - API reference:
      - Motion and BVH: reference-motion.md
      - Data and steps: reference-data.md
      - HSMM core: reference-hsmm.md
      - Models and training: reference-training.md
      - Synthesis and control: reference-synthesis.md
      - Files: reference-files.md
      - Errors: reference-errors.md

markdown_extensions:
  - admonition
  - toc:
      permalink: true

plugins:
  - search
  # the README sections, included (not copied) so that the site and the README never differ;
  # relative links and images are rewritten to the including page
  - include-markdown
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are Markdown with `**Arguments:**` / `**Returns:**` lists (the
            # equinox style), not Google or NumPy sections: render them as they are.
            docstring_style: null
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_bases: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
