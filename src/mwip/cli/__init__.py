"""The command line: ``mwip COMMAND``."""

from mwip.cli.commands import main

__all__ = ["main"]
