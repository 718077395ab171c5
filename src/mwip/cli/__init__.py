"""The command line: ``mwip COMMAND`` (:func:`main`).

One module per command group: :mod:`~mwip.cli.cases`, :mod:`~mwip.cli.study` (reproduce,
montecarlo, drive, tune), :mod:`~mwip.cli.run` (simulate, animate),
:mod:`~mwip.cli.design`, :mod:`~mwip.cli.export` (export-c), :mod:`~mwip.cli.firmware`
and :mod:`~mwip.cli.identify`; :mod:`~mwip.cli.parser` builds the parser from them and
:mod:`~mwip.cli._common` holds what they share.

Errors in arguments or files are reported in one line on stderr with exit status 2,
without a traceback.
"""

from __future__ import annotations

import os
import sys

from mwip._numba_cache import compile_notice, on_first_compile
from mwip.cli._common import CliError, Progress
from mwip.cli.parser import build_parser

__all__ = ["main"]

#: Said on stderr when a command compiles mwip's kernels, which only a cold numba cache
#: makes it do (a fresh install, or after an edit to the package). The time is that of
#: the first ``mwip simulate`` on an empty cache: about 9 s of CPU on a shared 2-core
#: EPYC (benchmarks/bench_loop.py); commands that run more kinds of loop compile longer.
COMPILING = compile_notice("the simulator", 10)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv: list[str] | None = None) -> int:
    """Run ``mwip`` with the arguments ``argv``.

    Parameters
    ----------
    argv : list of str, optional
        The arguments after ``mwip`` (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status: 0 on success, 2 for an error in the arguments or files (one line
        on stderr), 130 when interrupted, or the command's own status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from mwip.errors import MwipError

    def compiling() -> None:
        Progress(f"mwip {args.command}").note(COMPILING)

    try:
        with on_first_compile(compiling):
            return int(args.func(args) or 0)
    except (CliError, MwipError, ValueError, FileExistsError) as exc:
        print(f"mwip {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader closed the pipe (``mwip cases | head -1``): end quietly, as a program
        # ended by SIGPIPE does, and keep Python from complaining when it flushes stdout.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 128 + 13
    except OSError as exc:
        where = f" {str(exc.filename)!r}" if exc.filename else ""
        print(f"mwip {args.command}: error: cannot use{where}: {exc.strerror or exc}",
              file=sys.stderr)  # fmt: skip
        return 2
    except KeyboardInterrupt:
        print(f"mwip {args.command}: interrupted", file=sys.stderr)
        return 130
