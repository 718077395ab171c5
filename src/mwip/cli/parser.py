"""The ``mwip`` argument parser, built from the command modules.

Each module adds its commands to the subparsers (``add_<command>(sub)``) and sets their
``func``; the order below is the order of ``mwip --help``.
"""

from __future__ import annotations

import argparse

from mwip._version import VERSION
from mwip.cli.app import add_app
from mwip.cli.benchmark import add_benchmark
from mwip.cli.cases import add_cases
from mwip.cli.design import add_design
from mwip.cli.export import add_export_c
from mwip.cli.firmware import add_firmware
from mwip.cli.identify import add_identify
from mwip.cli.mjcf import add_mjcf
from mwip.cli.run import add_animate, add_simulate
from mwip.cli.study import add_drive, add_montecarlo, add_reproduce, add_tune

__all__ = ["build_parser", "COMMANDS"]

#: The commands' registrations, in the order of ``mwip --help``.
COMMANDS = (add_cases, add_reproduce, add_simulate, add_design, add_tune, add_drive,
            add_export_c, add_animate, add_montecarlo, add_benchmark, add_firmware,
            add_identify, add_mjcf, add_app)  # fmt: skip

_EPILOG = """\
examples:
  mwip cases                                  list the cases and their parameters
  mwip design --scenario scenarios/my_robot.toml   check gains and sampling for a robot
  mwip reproduce                              the paper's study -> results/reproduce-<time>/
  mwip reproduce --out my_run                 ... into my_run/ (must be empty, or --force)
  mwip simulate --case case2 --controller dscndo --plot run.png --csv run.csv
  mwip simulate --case case0 --controller lqr --scenario scenarios/my_robot.toml
  mwip montecarlo --n 1000 --controllers lqr-paper,dsc,dscndo --out mc_study
  mwip benchmark --small --out bench          every balance controller compared (small)
  mwip export-c --controller dscndo --scenario scenarios/my_robot.toml --out firmware/
  mwip animate my_run/trajectories.npz --case case2 --controller dscndo --out run.gif
  mwip simulate --case case0 --controller dscndo --excite prbs --log bal.csv
  mwip identify bal.csv --out ident           fit the robot to a log
  mwip app                                    push, drive and tune the robot live in a browser

Angles print in degrees; everything inside is SI with radians.
"""


def build_parser() -> argparse.ArgumentParser:
    """Build the ``mwip`` parser: one subcommand per registration of :data:`COMMANDS`.

    Returns
    -------
    argparse.ArgumentParser
        The parser; each subcommand's ``func`` runs it (:func:`mwip.cli.main`).
    """
    p = argparse.ArgumentParser(
        prog="mwip",
        description=(
            "Mobile wheeled inverted pendulum: the NDO-based dynamic surface controller of "
            "Huang et al. (IEEE TCST 2015), its LQR baseline, and a realistic sampled-data "
            "simulation of the paper's experiments."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {VERSION}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return p
