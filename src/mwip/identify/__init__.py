"""Parameter identification from logged experiments (``docs/identification.md``).

Turn logs of a robot (closed-loop balancing with an excitation, a wheels-up spin test, a
hanging-pendulum swing test; any combination) into the base parameters of the model
(m11, m12, m22, m33, Ibl, Gb, Dw, Db) with 95% intervals, an identifiability report, a
scenario file ready for ``mwip design`` / ``simulate`` / ``export-c``, and a validation
on a log that was not fitted::

    from mwip.identify import fit, read_log, validate, write_outputs
    result = fit(["balance.csv", "swing.csv"])
    print(result.status, result.message)   # the fit checks itself: "identified", or why not
    write_outputs(result, "ident", validation=validate(result, "balance2.csv"))

Command line: ``mwip identify balance.csv swing.csv --out ident``.
"""

from mwip.identify._diagnosis import CAUSES, MEASURED, PLAUSIBLE
from mwip.identify._excitation import PRBS, Chirp, Excitation, Excited, export_excitation_c
from mwip.identify._fit import FIT_PARAMETERS, FitOptions, noise_level
from mwip.identify._log import (
    MIN_DURATION,
    ExperimentLog,
    log_from_result,
    log_settings,
    read_log,
    write_log,
)
from mwip.identify._models import spin_test, swing_test
from mwip.identify._outputs import (
    OUTPUT_FILES,
    check_outputs,
    report_markdown,
    scenario_problem,
    scenario_toml,
    write_outputs,
)
from mwip.identify._realize import realize
from mwip.identify._result import (
    IDENTIFIED,
    NOT_USABLE,
    PARTIAL,
    Estimate,
    IdentificationResult,
    Validation,
    fit,
    validate,
)

__all__ = [
    "fit",
    "validate",
    "write_outputs",
    "FitOptions",
    "IdentificationResult",
    "Estimate",
    "Validation",
    "ExperimentLog",
    "read_log",
    "log_settings",
    "write_log",
    "log_from_result",
    "PRBS",
    "Chirp",
    "Excitation",
    "Excited",
    "export_excitation_c",
    "spin_test",
    "swing_test",
    "realize",
    "scenario_toml",
    "report_markdown",
    "noise_level",
    "FIT_PARAMETERS",
    "IDENTIFIED",
    "PARTIAL",
    "NOT_USABLE",
    "check_outputs",
    "scenario_problem",
    "OUTPUT_FILES",
    "MEASURED",
    "PLAUSIBLE",
    "CAUSES",
    "MIN_DURATION",
]
