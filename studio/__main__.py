"""``python -m studio``: the command line of :mod:`studio.cli`."""

import sys

from .cli import main

sys.exit(main())
