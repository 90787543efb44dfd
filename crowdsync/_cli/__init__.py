"""The ``crowdsync`` command line (``main.py``), its parser (``args.py``) and its commands."""
