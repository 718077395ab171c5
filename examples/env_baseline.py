"""The built-in controllers as policies in mwip/Balance-v0 or mwip/Drive-v0: their
episode returns.

Each controller acts through mwip.envs.ControllerPolicy (the same loop as
mwip.simulate). Two settings: Case 0 (the reference robot, flat ground) over seeds
0..S-1, and runs 0..N-1 of the Monte Carlo population with slopes in +-5 deg (seed 0;
in Drive-v0 run i's command is drawn with reset seed i). The maximum return is 2000
(one point per step of the 10 s protocol). ``--env drive`` adds the tracking
controllers; ``--motor reference-gearmotor`` puts the DC-motor model (a robot preset's
motor, rotor and gear) under every robot.

    python examples/env_baseline.py [--env balance|drive] [--seeds 10] [--runs 100]
                                    [--motor PRESET]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import mwip.envs  # noqa: F401 - registers mwip/Balance-v0
from mwip.control.catalog import ALL_CONTROLLERS, CONTROLLERS, controller_label
from mwip.envs import ControllerPolicy


def episode_return(env, policy, **reset) -> tuple[float, bool]:
    obs, _ = env.reset(**reset)
    policy.reset()
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += reward
        done = terminated or truncated
    return total, info["status"] == "fell"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10, help="noise seeds on Case 0")
    parser.add_argument("--runs", type=int, default=100, help="Monte Carlo runs")
    parser.add_argument("--env", choices=("balance", "drive"), default="balance")
    parser.add_argument("--motor", default=None, help="robot preset of the DC-motor model")
    args = parser.parse_args()
    drive = args.env == "drive"
    env_id = "mwip/Drive-v0" if drive else "mwip/Balance-v0"
    flat = gym.make(env_id, motor=args.motor)
    population = gym.make(env_id, slope_range_deg=5.0, motor=args.motor)
    print(f"env {env_id}, motor model: {args.motor or 'none (torque source)'}")
    print(
        f"| controller | Case 0: return, mean (min-max) over {args.seeds} seeds | "
        f"Monte Carlo runs 0-{args.runs - 1}, slopes +-5 deg: return, mean (min-max) | falls |"
    )
    print("|---|---|---|---|")
    for name in ALL_CONTROLLERS if drive else CONTROLLERS:
        policy = ControllerPolicy.from_name(name, flat)
        case0 = [episode_return(flat, policy, seed=s)[0] for s in range(args.seeds)]
        mc = [
            episode_return(population, policy, options={"run": i}, seed=i if drive else None)
            for i in range(args.runs)
        ]
        mc_ret = np.array([r for r, _ in mc])
        falls = sum(f for _, f in mc)
        print(
            f"| {controller_label(name)} | {np.mean(case0):.1f} ({min(case0):.1f}-{max(case0):.1f})"
            f" | {mc_ret.mean():.1f} ({mc_ret.min():.1f}-{mc_ret.max():.1f}) | {falls} |"
        )


if __name__ == "__main__":
    main()
