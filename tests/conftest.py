"""Shared set-up of the test suite, which mirrors the package: ``tests/plant/`` tests
``mwip.plant``, ``tests/sim/`` tests ``mwip.sim``, and so on.

The helpers shared by several test folders (``_loop_helpers``, ``_env_helpers``, the
golden recordings under ``data/``) live beside this file and are importable from every
folder.
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
