"""``python -m mwip``: the command line (:mod:`mwip.cli`)."""

import sys

from mwip.cli import main

sys.exit(main())
