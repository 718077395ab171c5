"""Excitation for identification: PRBS and chirp torques on top of any controller.

A balancing controller alone keeps the robot so still that a log of it says little about
the robot: the torque and the motion are set by the sensor noise through the controller.
Adding a known, rich torque signal (common mode for pitch and drive, differential for yaw)
makes every parameter visible. :class:`Excited` adds it in Python; ``mwip_excite.c`` /
``mwip_excite.h`` (:func:`export_excitation_c`) produce the same sequences on the robot.
"""

from __future__ import annotations

import math
import shutil
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import OutputExistsError

__all__ = ["PRBS", "Chirp", "Excitation", "Excited", "export_excitation_c"]

_LFSR_TAPS = 0xB400  # x^16 + x^14 + x^13 + x^11 + 1, maximal length (Galois form)


@dataclass(frozen=True)
class PRBS:
    """Pseudo-random binary sequence of ``+-amplitude`` (N m).

    A new bit every ``hold`` control periods, from a 16-bit maximal-length LFSR started
    at ``seed`` (1-65535).

    The bit rate sets the band: the spectrum is flat to about ``0.4 / (hold Ts)`` Hz.
    """

    amplitude: float
    hold: int = 10
    seed: int = 1

    def __post_init__(self) -> None:
        a = real_number("PRBS", "amplitude", self.amplitude, lo=0.0, lo_open=True, unit="N m")
        hold = whole_number("PRBS", "hold", self.hold, minimum=1, why="control periods per bit")
        seed = whole_number("PRBS", "seed", self.seed, minimum=1, maximum=0xFFFF)
        object.__setattr__(self, "amplitude", a)
        object.__setattr__(self, "hold", hold)
        object.__setattr__(self, "seed", seed)

    def values(self, n: int, sampling_period: float) -> np.ndarray:
        """Return the first ``n`` samples (N m); the same as ``mwip_prbs_next`` in C."""
        n_bits = -(-n // self.hold)
        bits = np.empty(n_bits, dtype=np.int8)
        x = self.seed
        for i in range(n_bits):
            lsb = x & 1
            x >>= 1
            if lsb:
                x ^= _LFSR_TAPS
            bits[i] = x & 1
        levels = np.where(bits == 1, self.amplitude, -self.amplitude)
        return np.repeat(levels, self.hold)[:n]


@dataclass(frozen=True)
class Chirp:
    """Linear sweep from ``f0`` to ``f1`` Hz, repeated every ``period`` s.

    ``amplitude sin(2 pi (f0 tau + (f1 - f0) tau^2 / (2 period)))`` (N m), tau the time
    into the sweep.
    """

    amplitude: float
    f0: float = 0.2
    f1: float = 5.0
    period: float = 20.0

    def __post_init__(self) -> None:
        for name, unit in (("amplitude", "N m"), ("f0", "Hz"), ("f1", "Hz"), ("period", "s")):
            value = real_number("Chirp", name, getattr(self, name), lo=0.0, lo_open=True,
                                unit=unit)  # fmt: skip
            object.__setattr__(self, name, value)

    def values(self, n: int, sampling_period: float) -> np.ndarray:
        """Return the first ``n`` samples (N m); the same as ``mwip_chirp_next`` in C."""
        n_sweep = max(int(math.floor(self.period / sampling_period + 0.5)), 1)
        tau = (np.arange(n) % n_sweep) * sampling_period
        phase = self.f0 * tau + (self.f1 - self.f0) * tau * tau / (2.0 * self.period)
        return self.amplitude * np.sin(2.0 * math.pi * phase)


@dataclass(frozen=True)
class Excitation:
    """Torques added to the controller's: ``u_r += e_c + e_d``, ``u_l += e_c - e_d``.

    ``common`` (e_c) excites pitch and drive, ``differential`` (e_d) yaw; either may be
    None. :meth:`identification` is the default experiment of ``docs/identification.md``.
    """

    common: PRBS | Chirp | None = None
    differential: PRBS | Chirp | None = None

    def torques(self, n: int, sampling_period: float) -> np.ndarray:
        """(n, 2) added torques [u_r, u_l] (N m) for the first n control periods."""
        e_c = self.common.values(n, sampling_period) if self.common else np.zeros(n)
        e_d = self.differential.values(n, sampling_period) if self.differential else np.zeros(n)
        return np.stack([e_c + e_d, e_c - e_d], axis=1)

    @classmethod
    def identification(cls, scale: float = 1.0) -> Excitation:
        """Build the default excitation of an identification experiment.

        PRBS of 0.06 N m common mode (a bit every 10 periods, 50 ms at Ts = 5 ms) and
        0.2 N m differential (every 40 periods), times ``scale``: sized for the reference
        robot under DSCNDO at Ts = 5 ms (tilt about 1.5 deg RMS, yaw within +-4 deg, torque
        below 0.6 N m of the 1.5 N m limit).
        """
        return cls(
            common=PRBS(0.06 * scale, hold=10, seed=0xACE1),
            differential=PRBS(0.2 * scale, hold=40, seed=0x1D2B),
        )


class Excited:
    """``controller`` with ``excitation`` added to its torque.

    A controller of the :mod:`mwip.control.base` interface (``reset``/``step``/``applied``).

    The wrapped controller is told the torque actually applied (controller plus
    excitation, after the actuator limit), so an observer inside it knows the excitation
    is an input and not a disturbance. The memory is ``(inner memory, sample index)``.
    """

    def __init__(self, controller, excitation: Excitation):
        self.controller = controller
        self.excitation = excitation
        self.sampling_period = getattr(controller, "sampling_period", 0.005)
        self.torque_limit = getattr(controller, "torque_limit", math.inf)
        self.name = f"{getattr(controller, 'name', 'controller')}+excitation"
        self._table = excitation.torques(1 << 14, self.sampling_period)

    def torque(self, k: int) -> np.ndarray:
        """Return the added torque [u_r, u_l] (N m) at sample ``k``."""
        if k >= len(self._table):  # each sequence's prefix is fixed: extend by doubling
            n = len(self._table)
            while n <= k:
                n *= 2
            self._table = self.excitation.torques(n, self.sampling_period)
        return self._table[k]

    def reset(self, y0):
        """Return the memory for the first measurement ``y0``: (inner memory, 0)."""
        return (self.controller.reset(y0), 0)

    def step(self, memory, y):
        """Run one sample: the controller's torque plus the excitation, next memory."""
        inner, k = memory
        torque, inner = self.controller.step(inner, y)
        return np.asarray(torque, dtype=np.float64) + self.torque(k), (inner, k + 1)

    def applied(self, memory, torque):
        """Tell the wrapped controller the torque actually applied (N m)."""
        inner, k = memory
        applied = getattr(self.controller, "applied", None)
        if applied is not None:
            inner = applied(inner, torque)
        return (inner, k)


def export_excitation_c(out_dir: str | Path, *, overwrite: bool = False) -> list[Path]:
    """Write ``mwip_excite.h`` and ``mwip_excite.c`` (C99) into ``out_dir``."""
    out = Path(out_dir)
    src = resources.files("mwip").joinpath("data/excitation")
    targets = [out / name for name in ("mwip_excite.h", "mwip_excite.c")]
    for path in targets:
        if path.exists() and not overwrite:
            raise OutputExistsError(f"{path} already exists; pass overwrite=True (--force)")
    out.mkdir(parents=True, exist_ok=True)
    for path in targets:
        with resources.as_file(src.joinpath(path.name)) as f:
            shutil.copyfile(f, path)
    return targets
