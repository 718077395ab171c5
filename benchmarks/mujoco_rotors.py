"""Open-loop residual of the MuJoCo plant against mwip.plant.model for the robots as built
(mwip.plant.robots: geared motors with rotor inertia), with the rotors, without them on both
sides, and the MJCF without rotors against the model with them (what the plant did
before the rotors were modelled). The "5 deg slope, turning" start of docs/mujoco.md.

Run: ``python benchmarks/mujoco_rotors.py`` (needs ``pip install 'mwip[mujoco]'``).
"""

from __future__ import annotations

import math

import numpy as np

from mwip.mujoco.plant import open_loop, open_loop_residual
from mwip.plant.model import STATE_NAMES
from mwip.plant.robots import ROBOTS

STATE = (0, 0.05, 0.5, 1.0, -0.69, 2.0)
TORQUE = (0.05, -0.01)
SLOPE = math.radians(5.0)
KEYS = ("theta", "psi", "alpha", "theta_dot", "psi_dot", "alpha_dot", "x")


def row(label: str, horizon: float, error: dict) -> None:
    print(f"| {label} | {horizon:.3f} | " + " | ".join(f"{error[k]:.1e}" for k in KEYS) + " |")


def main() -> None:
    print("| robot | horizon (s) | " + " | ".join(KEYS) + " |")
    print("|---" * (len(KEYS) + 2) + "|")
    for name, preset in ROBOTS.items():
        p = preset.params
        bare = p.replace(rotor_inertia=0.0)
        r = open_loop_residual(p, STATE, TORQUE, slope=SLOPE)
        row(f"{name}, rotors in both", r.horizon, r.error)
        r0 = open_loop_residual(bare, STATE, TORQUE, slope=SLOPE)
        row(f"{name}, rotors in neither", r0.horizon, r0.error)
        # MuJoCo with against without rotors over the rotor run's horizon: about what the
        # MJCF without rotors missed of the model with them.
        _, geared = open_loop(p, STATE, TORQUE, slope=SLOPE, duration=r.horizon)
        _, without = open_loop(bare, STATE, TORQUE, slope=SLOPE, duration=r.horizon)
        n = min(len(geared), len(without))
        diff = np.abs(geared[:n] - without[:n]).max(axis=0)
        effect = {k: float(diff[STATE_NAMES.index(k)]) for k in KEYS}
        row(f"{name}, MuJoCo with vs without rotors (their effect)", r.horizon, effect)


if __name__ == "__main__":
    main()
