"""How a resumable study continues the one in its folder: one rule for every command.

A resumable study (:func:`mwip.studies.montecarlo.run`, :func:`mwip.studies.tune.tune`;
``mwip montecarlo`` and ``mwip tune`` with ``--resume``) stores the arguments that decide
its results in its folder. Resuming it:

- needs the folder (:data:`RESUME_NEEDS_OUT`), and a folder that holds a study is never
  started over without ``--resume`` (:func:`holds_a_study`);
- takes every argument not given from the folder, then from the default
  (:func:`given_over_stored`);
- refuses any argument that differs from the folder's, naming each field with both
  values (:func:`check_continues`), except the budget (the runs of a Monte Carlo study,
  the evaluations of a search), which may grow but never shrink;
- marks the folder ``INCOMPLETE`` (:func:`mwip._files.mark_incomplete`) before the first
  file changes, and clears the mark only when its tables are whole again.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from mwip.errors import OutputExistsError, ParameterError

__all__ = ["RESUME_NEEDS_OUT", "holds_a_study", "given_over_stored", "check_continues"]

#: The error of a resume without a folder.
RESUME_NEEDS_OUT = "--resume needs --out DIR, the folder of the study to continue"


def holds_a_study(out: Path) -> OutputExistsError:
    """Return the error for a start (no ``--resume``) on a folder that holds a study."""
    return OutputExistsError(
        f"output folder {str(out)!r} holds a study; pass --resume (resume=True) to continue "
        "it, or choose another --out"
    )


def given_over_stored(given: Mapping, stored: Mapping | None) -> dict:
    """Return the arguments given (those not None) over those the folder stores.

    Parameters
    ----------
    given : mapping
        The arguments given; None means not given.
    stored : mapping or None
        The arguments of the study on disk (None: no study there).

    Returns
    -------
    dict
        ``stored`` updated with every given argument; what neither holds takes its default
        where the study is built.
    """
    return {**(stored or {}), **{k: v for k, v in given.items() if v is not None}}


def check_continues(
    out: Path,
    stored: Mapping,
    wanted: Mapping,
    *,
    budget: str | None = None,
    options: Mapping[str, str] | None = None,
) -> None:
    """Refuse to resume the study in ``out`` with arguments that do not continue it.

    Parameters
    ----------
    out : Path
        The study folder (named in the message).
    stored : mapping
        The arguments on disk, JSON values.
    wanted : mapping
        The arguments given, JSON values, under the same keys.
    budget : str, optional
        The key of the budget (a whole number) that may grow but not shrink; every other
        key must be equal.
    options : mapping, optional
        The command-line option of each key (``{"max_evals": "--evals"}``), named beside
        the key in the message, so that it names what the user typed.

    Raises
    ------
    ParameterError
        Naming every differing field with its value on disk and the value given, or the
        budget that would shrink.
    """
    options = options or {}

    def name(key: str) -> str:
        return f"{key} ({options[key]})" if key in options else key

    keys = sorted((set(stored) | set(wanted)) - {budget})
    diff = [k for k in keys if stored.get(k) != wanted.get(k)]
    if diff:
        details = "; ".join(
            f"{name(k)}: on disk {stored.get(k)!r}, given {wanted.get(k)!r}" for k in diff
        )
        raise ParameterError(
            f"cannot resume {str(out)!r}: the arguments differ from the study on disk "
            f"({details}); give the same arguments or choose another --out"
        )
    if budget is not None and wanted[budget] < stored[budget]:
        raise ParameterError(
            f"cannot resume {str(out)!r} with {name(budget)} = {wanted[budget]}: the study "
            f"on disk has {budget} = {stored[budget]}, and a study can grow but not shrink"
        )
