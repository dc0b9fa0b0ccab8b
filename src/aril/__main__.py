"""``python -m aril``: the same command line as ``aril``."""

import sys

from aril.cli import main

sys.exit(main())
