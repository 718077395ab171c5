"""The cost of a controller step on the emulated chips, over a whole protocol.

:func:`chip_costs` builds each controller's firmware for each chip, runs the protocol
with the chip in the loop (:func:`mwip.firmware.pil.run_pil`, every step counted:
executed instructions on the Cortex-M3, CPU cycles on the ATmega328P), checks the run
against the Python controller (:func:`mwip.firmware.pil.agreement`) and returns one
:class:`ChipCost` per (controller, chip); :func:`cost_table` prints them as the table of
docs/benchmark.md ("Cost on the chips"). The counts are deterministic for an image and
its inputs: they do not depend on the host's load.

The first step is left out of the mean and the maximum (:func:`step_costs`): it runs
after reset, where the observers have no interval to advance over.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mwip.firmware._build import build_firmware
from mwip.firmware._targets import get_target
from mwip.firmware.pil import Agreement, PILRun, agreement, run_pil

__all__ = ["ChipCost", "chip_costs", "cost_table", "step_costs"]

_TARGETS = ("cortex-m3", "atmega328p")


def step_costs(run: PILRun) -> np.ndarray:
    """Return the counted cost of every step of ``run`` but the first (module docstring).

    Parameters
    ----------
    run : PILRun
        A run whose steps were counted.

    Returns
    -------
    ndarray of int
        Instructions (Cortex-M3) or cycles (ATmega328P) per step; empty if not counted.
    """
    cost = run.step_cost
    if cost is None or cost.size == 0:
        return np.zeros(0, dtype=np.int64)
    return cost[1:] if cost.size > 1 else cost


@dataclass(frozen=True)
class ChipCost:
    """One controller on one chip over the protocol.

    Attributes
    ----------
    controller : str
        Its catalogue name.
    target : str
        ``"cortex-m3"`` or ``"atmega328p"``.
    precision : str
        The C scalar type (always ``"float"`` on the ATmega328P).
    unit : str
        ``"instructions"`` (Cortex-M3) or ``"cycles"`` (ATmega328P).
    mean, max : float, int
        Per step (the first one left out).
    max_step : int
        The step (index in the run) where the maximum occurred.
    budget_cycles : float
        CPU cycles of one sampling period at the chip's clock.
    steps : int
        Steps of the run.
    outcome : str
        The run's message (completed / fell).
    flash_bytes, ram_bytes : int
        Image size; static RAM plus the measured peak stack.
    agreement : Agreement
        The run against the Python controller.
    """

    controller: str
    target: str
    precision: str
    unit: str
    mean: float
    max: int
    max_step: int
    budget_cycles: float
    steps: int
    outcome: str
    flash_bytes: int
    ram_bytes: int
    agreement: Agreement

    @property
    def max_percent(self) -> float:
        """The maximum as % of a period's cycles (a lower bound for instructions)."""
        return 100.0 * self.max / self.budget_cycles


def chip_costs(
    names,
    *,
    targets=_TARGETS,
    case: str = "case0",
    protocol=None,
    precision: str = "double",
    duration: float | None = None,
    workdir: str | Path | None = None,
) -> list[ChipCost]:
    """Run each controller of ``names`` on each chip over the protocol; return the costs.

    Parameters
    ----------
    names : sequence of str
        Catalogue names (:data:`mwip.control.catalog.EXPORTABLE_CONTROLLERS`).
    targets : sequence of str
        The chips (default both).
    case : str
        The plant of the runs (default ``"case0"``).
    protocol : Protocol, optional
        Default: the paper's (:func:`mwip.paper_protocol`, 10 s).
    precision : {"double", "float"}
        On the Cortex-M3 (the ATmega328P is always float).
    duration : float, optional
        Overrides the protocol's duration, s.
    workdir : str or Path, optional
        Keeps the images there (default: a temporary folder).

    Returns
    -------
    list of ChipCost
        In the order of ``names``, then ``targets``.
    """
    from mwip.plant.cases import get_case
    from mwip.sim.protocol import make_controller, paper_protocol

    proto = protocol if protocol is not None else paper_protocol()
    if duration is not None:
        proto = proto.replace(duration=duration)
    plant = get_case(case)
    scenario = proto.scenario(plant)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mwip-cost-") as tmp:
        root = Path(workdir) if workdir is not None else Path(tmp)
        for name in names:
            controller = make_controller(name, plant, proto)
            for target_name in targets:
                target = get_target(target_name)
                fw = build_firmware(controller, target, root / f"{name}-{target.name}",
                                    precision=precision, overwrite=True)  # fmt: skip
                run = run_pil(controller, scenario, fw, count_instructions=True)
                cost = step_costs(run)
                at = int(np.argmax(cost)) + (1 if len(cost) < run.result.measurement.shape[0]
                                             else 0)  # fmt: skip
                rows.append(ChipCost(
                    controller=name, target=target.name, precision=fw.precision,
                    unit=target.counter_unit, mean=float(cost.mean()), max=int(cost.max()),
                    max_step=at, budget_cycles=target.cycles_per_period(
                        controller.sampling_period),
                    steps=len(run.result.measurement), outcome=run.result.message,
                    flash_bytes=fw.flash_bytes, ram_bytes=run.ram_bytes,
                    agreement=agreement(run, controller),
                ))  # fmt: skip
    return rows


def cost_table(rows: list[ChipCost]) -> str:
    """Return ``rows`` as a Markdown table, one line per controller, both chips side by side.

    Parameters
    ----------
    rows : list of ChipCost
        From :func:`chip_costs`.

    Returns
    -------
    str
    """
    by_name: dict[str, dict[str, ChipCost]] = {}
    for r in rows:
        by_name.setdefault(r.controller, {})[r.target] = r
    targets = [t for t in _TARGETS if any(t in v for v in by_name.values())]
    head = ["controller"]
    for t in targets:
        r = next(v[t] for v in by_name.values() if t in v)
        head += [f"{t} {r.unit}/step, mean / max", f"max, % of {r.budget_cycles:,.0f}",
                 f"{t} flash / RAM, B", f"{t} vs Python, torque (rel.)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, per in by_name.items():
        cells = [name]
        for t in targets:
            got = per.get(t)
            if got is None:
                cells += ["", "", "", ""]
                continue
            cells += [f"{got.mean:,.0f} / {got.max:,}", f"{got.max_percent:.1f} %",
                      f"{got.flash_bytes:,} / {got.ram_bytes:,}",
                      f"{got.agreement.torque_rel:.2g}"
                      + ("" if got.agreement.same_outcome else ", DIFFERENT outcome")]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
