"""``python -m crowdsync``: the ``crowdsync`` command line."""

import sys

from ._cli.main import main

sys.exit(main())
