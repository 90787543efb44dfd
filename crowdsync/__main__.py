"""``python -m crowdsync``: the ``crowdsync`` command line."""

import sys

from ._cli import main

sys.exit(main())
