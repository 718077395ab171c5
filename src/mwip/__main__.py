import sys

from mwip.cli.commands import main

sys.exit(main())
