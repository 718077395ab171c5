"""Train a PPO policy on mwip/Balance-v0 and compare it with DSCNDO on the Monte Carlo
population.

Both act through the same loop: the simulator's plant, sensors (noise, quantised
encoders) and torque limit, the protocol's pushes. PPO trains with domain randomisation
(each episode a robot drawn as in the Monte Carlo study: parameters +-20 %, a payload,
a slope in +-5 deg); both are then evaluated on runs 0..N-1 of that study (seed 0), which
the training never picks on purpose (it draws run indices at random in [0, 2**63)).
DSCNDO is designed on the nominal robot, as everywhere in mwip; its numbers here are
checked against mwip.studies.montecarlo.run on the same runs.

Needs stable-baselines3 (``pip install torch==2.13.0`` first for the CPU build, then
``pip install 'mwip[rl-train]'``)::

    python examples/train_ppo.py --timesteps 1000000 --runs 100 --save ppo_balance
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from mwip.envs import BalanceEnv, ControllerPolicy
from mwip.studies import montecarlo

SLOPE_RANGE_DEG = 5.0
PERTURB = 0.2
STUDY_SEED = 0


def make_env() -> BalanceEnv:
    return BalanceEnv(
        randomize=True, perturb=PERTURB, slope_range_deg=SLOPE_RANGE_DEG, study_seed=STUDY_SEED
    )


def episode(env: BalanceEnv, act, run: int) -> dict:
    """Run Monte Carlo run ``run`` with ``act(obs, start) -> action``; its metrics."""
    obs, _ = env.reset(seed=run, options={"run": run})
    theta, alpha = [env.state[1]], [env.state[2]]
    start_xy = env.state[6:8]
    total, start, done = 0.0, True, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs, start))
        start = False
        total += reward
        theta.append(env.state[1])
        alpha.append(env.state[2])
        done = terminated or truncated
    theta, alpha = np.asarray(theta), np.asarray(alpha)
    return {
        "return": total,
        "fell": info["status"] == "fell",
        "rms_tilt_rad": math.sqrt(float(np.mean(theta**2))),
        "rms_yaw_rad": math.sqrt(float(np.mean(alpha**2))),
        "drift_m": float(np.hypot(*(env.state[6:8] - start_xy))),
        "duration_s": env.time,
    }


def summary(name: str, rows: list[dict]) -> str:
    fell = sum(r["fell"] for r in rows)
    tilt = np.degrees([r["rms_tilt_rad"] for r in rows])
    yaw = np.degrees([r["rms_yaw_rad"] for r in rows])
    drift = np.array([r["drift_m"] for r in rows])
    ret = np.array([r["return"] for r in rows])
    return (
        f"| {name} | {len(rows)} | {fell} | {np.median(tilt):.3f} / {np.percentile(tilt, 95):.3f}"
        f" | {np.median(yaw):.3f} / {np.percentile(yaw, 95):.3f}"
        f" | {np.median(drift):.2f} / {np.percentile(drift, 95):.2f}"
        f" | {ret.mean():.0f} ({ret.min():.0f}-{ret.max():.0f}) |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--timesteps", type=int, default=1_000_000, help="PPO training steps")
    parser.add_argument("--runs", type=int, default=100, help="Monte Carlo runs to evaluate")
    parser.add_argument("--envs", type=int, default=8, help="environments PPO collects from")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--save", default=None, help="save the policy and normaliser here")
    args = parser.parse_args()
    try:
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import VecNormalize
    except ImportError:
        raise SystemExit(
            "this example needs stable-baselines3: pip install torch==2.13.0, then "
            "pip install 'mwip[rl-train]'"
        ) from None
    torch.set_num_threads(1)  # small networks: threads cost more than they give

    # --- DSCNDO on the population, checked against the Monte Carlo study --------------
    env = make_env()
    dscndo = ControllerPolicy.from_name("dscndo", env)
    base = [episode(env, lambda o, s: dscndo(o, episode_start=s), i) for i in range(args.runs)]
    spec = montecarlo.MonteCarloSpec(
        n=args.runs, controllers=("dscndo",), perturb=PERTURB, slope_range=SLOPE_RANGE_DEG,
        seed=STUDY_SEED,
    )  # fmt: skip
    table = montecarlo.run(spec, execution=montecarlo.Execution(workers=1))
    mc = table["rms_tilt_rad"]
    env_tilt = np.array([r["rms_tilt_rad"] for r in base])
    print(
        "DSCNDO in the env vs mwip.studies.montecarlo.run, same runs: max |RMS tilt difference| = "
        f"{np.max(np.abs(env_tilt - mc)):.1e} rad; falls {sum(r['fell'] for r in base)} vs "
        f"{int(table['fell'].sum())}"
    )

    # --- PPO ------------------------------------------------------------------------------
    venv = VecNormalize(
        make_vec_env(make_env, n_envs=args.envs, seed=args.seed), gamma=0.99, clip_obs=10.0
    )
    model = PPO(
        "MlpPolicy", venv, n_steps=512, batch_size=256, n_epochs=10, gamma=0.99,
        gae_lambda=0.95, learning_rate=3e-4, clip_range=0.2, seed=args.seed, verbose=0,
        policy_kwargs={"log_std_init": -1.0},
    )  # fmt: skip
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    train_s = time.perf_counter() - t0
    print(f"PPO: {args.timesteps} steps in {train_s:.0f} s ({args.timesteps / train_s:.0f}/s)")
    if args.save:
        model.save(args.save)
        venv.save(f"{args.save}_vecnormalize.pkl")
    venv.training = False

    def ppo_act(obs, start):
        action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        return action

    learned = [episode(env, ppo_act, i) for i in range(args.runs)]

    print()
    print(
        f"Monte Carlo runs 0-{args.runs - 1} (seed {STUDY_SEED}, perturb {PERTURB}, slopes "
        f"+-{SLOPE_RANGE_DEG} deg), protocol of the reproduction study:"
    )
    print()
    print("| policy | runs | fell | RMS tilt (deg): median / p95 | RMS yaw (deg): median / p95 "
          "| drift (m): median / p95 | return: mean (min-max) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    print(summary("DSCNDO", base))
    print(summary(f"PPO ({args.timesteps} steps)", learned))


if __name__ == "__main__":
    main()
