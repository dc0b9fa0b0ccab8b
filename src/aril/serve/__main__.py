"""``python -m aril.serve ARGS`` is ``aril serve ARGS``."""

import sys

from aril.cli.serve import main

sys.exit(main())
