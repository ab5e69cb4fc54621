"""``python -m r3m``: the same command line as ``r3m``."""

import sys

from r3m.cli import main

sys.exit(main())
