# The documentation site: `pip install -e ".[docs]"`, then
#   mkdocs build --strict -f docs/mkdocs.yml      (writes docs/site/; warnings are errors)
#   mkdocs serve -f docs/mkdocs.yml               (a live preview at http://127.0.0.1:8000)
site_name: crowdsync
site_description: Support-phase synchronization of blended motions for crowds, on JAX.
docs_dir: pages
site_dir: site
strict: true
theme:
  name: mkdocs
nav:
  - Home: index.md
  - Concepts: concepts.md
  - Guide:
      - How the synchronization works: guide/synchronization.md
      - Your clips: guide/clips.md
      - Simulator tracks: guide/tracks.md
      - Getting the animation out: guide/output.md
      - The command line: guide/cli.md
      - Speed, compile cache, sharding: guide/performance.md
      - Bad input: guide/bad-input.md
      - Departures from the paper: guide/paper.md
      - Data and acknowledgement: guide/data.md
      - Working on crowdsync: guide/developing.md
  - API:
      - Overview: api/index.md
      - crowdsync (the synchronizer): api/crowdsync.md
      - crowdsync.motion: api/motion.md
      - crowdsync.pose: api/pose.md
      - crowdsync.tracks: api/tracks.md
      - crowdsync.export: api/export.md
      - crowdsync.plot: api/plot.md
      - crowdsync.samples: api/samples.md
  - Changelog: changelog.md
markdown_extensions:
  - toc:
      permalink: true
  - admonition
  - tables
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [..]
          options:
            extensions:
              - griffe_roles.py:SphinxRoles   # Sphinx roles in docstrings as inline code
            docstring_style: google
            # Types are written in the docstrings' text (float32[N, A]), not as annotations, and
            # related arguments share one entry ("fade_in, fade_out: ..."), which griffe cannot
            # match to the signature.
            docstring_options:
              warn_missing_types: false
              warn_unknown_params: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            show_signature_annotations: false
            separate_signature: true
            merge_init_into_class: true
            filters: ["!^_"]
