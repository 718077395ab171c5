import sys

from mwip.cli import main

sys.exit(main())
