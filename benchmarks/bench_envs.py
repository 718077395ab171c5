"""Speed of the Gymnasium environments where RL users wait, against references in the same run.

The workload is an agent early in training: uniformly random actions over the whole
action space (seeded, drawn before the timing), episodes that end every few dozen steps,
and every reset inside the timing, as a training loop pays them.

- Single env: ``step()`` calls per second, resets included, of
  ``gym.make("mwip/Balance-v0")`` against Gymnasium's MuJoCo ``InvertedPendulum-v5``
  (``gym.make``, both with Gymnasium's default wrappers) under the same random policy;
  ``reset()`` calls per second of both alone. Target: >= 3x InvertedPendulum with
  random actions, resets included.
- Vector env: env steps per second of ``BalanceVectorEnv(256)`` on one thread (numba's
  threads set to 1) with random actions, the finished robots reset inside the compiled
  step (next-step autoreset), with the plant in SIMD lanes (the default) and with the
  scalar step (``lanes=False``), and their ratio; whether the lane loop is vectorised
  (packed AVX arithmetic in its assembly, no libm call). Target: >= 600 k env steps/s
  on one core, with the lanes.
- Second, labelled rows: the designed LQR's linear feedback on the measurement, which
  never falls (the stepping alone; in the single env only ``step()`` is timed), as the
  earlier versions of this benchmark measured; the vector env on 2 threads;
  ``SyncVectorEnv`` over 256 single envs.
- Drive-v0 and the DC-motor model against Balance-v0 (random actions, resets included).

Every case runs ``ROUNDS`` interleaved rounds (a burst of load from another process hits
all cases alike); the tables give the median and the spread (min-max) over the rounds,
and the ratios are computed round by round (robust on a shared machine).

Run: ``python benchmarks/bench_envs.py`` (needs ``pip install 'gymnasium[mujoco]'``, in
the ``bench`` extra). Takes about a minute.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import gymnasium as gym
import numba
import numpy as np

import mwip
import mwip.envs
from _asm import simd_line
from _machine import cpuinfo, load_line, usable_cpus
from mwip.envs import BalanceEnv, BalanceVectorEnv, DriveEnv, DriveVectorEnv
from mwip.sim.protocol import make_controller

N_ROBOTS = 256
ROUNDS = 5
SINGLE_STEPS = 20_000
VECTOR_STEPS = 400


def line(text: str = "") -> None:
    print(text, flush=True)


def machine() -> None:
    cpu, _ = cpuinfo()
    line(f"machine: {cpu}; {os.cpu_count()} logical CPUs ({usable_cpus()} usable)")
    line(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"gymnasium {gym.__version__}, mwip {mwip.__version__}"
    )
    line(load_line())
    if os.getloadavg()[0] > 0.5:
        line("WARNING: other processes are using the CPUs; rates are pessimistic, ratios hold")


def spread(values) -> str:
    """Median (min-max) of a list of rates."""
    return f"{statistics.median(values):10.0f} ({min(values):.0f}-{max(values):.0f})"


def ratio_spread(values) -> str:
    return f"{statistics.median(values):.2f}x ({min(values):.2f}-{max(values):.2f})"


def random_actions(space: gym.spaces.Box, n: int, seed: int) -> np.ndarray:
    """``n`` actions uniform over ``space`` (seeded), in the space's dtype."""
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (n, *space.shape)).astype(space.dtype)


def random_run(env, actions: np.ndarray) -> tuple[float, float, float]:
    """Steps per second, resets per second and steps per CPU second, resets included."""
    env.reset(seed=0)
    resets = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
            resets += 1
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    return len(actions) / elapsed, resets / elapsed, len(actions) / cpu


def reset_rate(env, n: int) -> float:
    """reset() calls per second."""
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n):
        env.reset()
    return n / (time.perf_counter() - t0)


def policy_rate(env, action_of, n_steps: int) -> float:
    """step() calls per second under a feedback policy; resets happen outside the timing."""
    obs, _ = env.reset(seed=0)
    elapsed = 0.0
    for _ in range(n_steps):
        action = action_of(obs)
        t0 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - t0
        if terminated or truncated:
            obs, _ = env.reset()
    return n_steps / elapsed


def vector_random(vec, actions: np.ndarray) -> tuple[float, float, float]:
    """Env steps per second, episode ends per second and env steps per CPU second."""
    vec.reset(seed=0)
    ends = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = vec.step(a)
        ends += int(np.count_nonzero(terminated | truncated))
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    steps = vec.num_envs * len(actions)
    return steps / elapsed, ends / elapsed, steps / cpu


def vector_policy(vec, action_of, n_steps: int) -> float:
    obs, _ = vec.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, _, _, _ = vec.step(action_of(obs))
    return vec.num_envs * n_steps / (time.perf_counter() - t0)


def rounds(cases: dict, warm) -> dict[str, list]:
    """Run every case ``ROUNDS`` times, interleaved, after one warm-up call each."""
    for fn in cases.values():
        warm(fn)
    out: dict[str, list] = {name: [] for name in cases}
    for _ in range(ROUNDS):
        for name, fn in cases.items():
            out[name].append(fn())
    return out


def single_env(gain: np.ndarray) -> float:
    balance = gym.make("mwip/Balance-v0")
    pendulum = gym.make("InvertedPendulum-v5")
    a_bal = random_actions(balance.action_space, SINGLE_STEPS, seed=1)
    a_pen = random_actions(pendulum.action_space, SINGLE_STEPS, seed=1)

    def feedback(obs):
        return np.clip(gain @ obs, -1.0, 1.0)

    zero = np.zeros(1, dtype=pendulum.action_space.dtype)
    cases = {
        "balance random": lambda: random_run(balance, a_bal),
        "pendulum random": lambda: random_run(pendulum, a_pen),
        "balance reset": lambda: reset_rate(balance, 2000),
        "pendulum reset": lambda: reset_rate(pendulum, 2000),
        "balance lqr": lambda: policy_rate(balance, feedback, SINGLE_STEPS),
        "pendulum zero": lambda: policy_rate(pendulum, lambda o: zero, SINGLE_STEPS),
    }
    r = rounds(cases, lambda fn: fn())
    steps = {k: [x[0] for x in v] for k, v in r.items() if k.endswith("random")}
    resets = {k: [x[1] for x in v] for k, v in r.items() if k.endswith("random")}
    cpu = {k: [x[2] for x in v] for k, v in r.items() if k.endswith("random")}
    line(f"single env, gym.make(...), {ROUNDS} interleaved rounds: median (min-max)")
    line(f"  random actions (uniform, seeded), resets included, {SINGLE_STEPS} steps a round:")
    line("                            steps/s (wall)           resets/s       steps per CPU s")
    for key, name in (("balance random", "mwip/Balance-v0"),
                      ("pendulum random", "InvertedPendulum-v5")):  # fmt: skip
        line(f"    {name:22s} {spread(steps[key])} {spread(resets[key])} {spread(cpu[key])}")
    ratio = [a / b for a, b in zip(steps["balance random"], steps["pendulum random"], strict=True)]
    line(f"    ratio Balance-v0 / InvertedPendulum-v5: {ratio_spread(ratio)}   (target >= 3x)")
    ratio_cpu = [a / b for a, b in zip(cpu["balance random"], cpu["pendulum random"], strict=True)]
    line(f"    the same per CPU second:                {ratio_spread(ratio_cpu)}")
    met = statistics.median(ratio) >= 3.0
    line(f"    target {'met' if met else 'NOT met'}")
    line("  reset() alone, 2000 a round:       resets/s")
    line(f"    {'mwip/Balance-v0':22s} {spread(r['balance reset'])}")
    line(f"    {'InvertedPendulum-v5':22s} {spread(r['pendulum reset'])}")
    rr = [b / a for a, b in zip(r["balance reset"], r["pendulum reset"], strict=True)]
    line(f"    Balance-v0 reset time / InvertedPendulum-v5's: {ratio_spread(rr)}")
    line("  second row: policies that never fall, only step() timed (resets left out):")
    line(f"    {'Balance-v0, LQR':22s} {spread(r['balance lqr'])}")
    line(f"    {'InvertedPendulum, zero':22s} {spread(r['pendulum zero'])}")
    lr = [a / b for a, b in zip(r["balance lqr"], r["pendulum zero"], strict=True)]
    line(f"    ratio: {ratio_spread(lr)}")
    line()
    return statistics.median(steps["balance random"])


def vector_env(gain: np.ndarray, single_rate: float) -> None:
    numba.set_num_threads(1)
    vec1 = BalanceVectorEnv(N_ROBOTS, threads=1)
    vec2 = BalanceVectorEnv(N_ROBOTS, threads=2)
    scalar1 = BalanceVectorEnv(N_ROBOTS, threads=1, lanes=False)
    actions = random_actions(vec1.action_space, VECTOR_STEPS, seed=2)
    vec_gain = gain.T

    def feedback(obs):
        return np.clip(obs @ vec_gain, -1.0, 1.0)

    sync = gym.vector.SyncVectorEnv([BalanceEnv for _ in range(N_ROBOTS)])
    cases = {
        "random 1": lambda: vector_random(vec1, actions),
        "random 2": lambda: vector_random(vec2, actions),
        "scalar 1": lambda: vector_random(scalar1, actions),
        "lqr 1": lambda: vector_policy(vec1, feedback, VECTOR_STEPS),
        "sync random": lambda: vector_random(sync, actions[:40]),
    }
    r = rounds(cases, lambda fn: fn())
    line(f"vector env, {N_ROBOTS} robots, {ROUNDS} interleaved rounds of {VECTOR_STEPS} steps:")
    line("                                     env steps/s (wall)       episode ends/s"
         "   env steps per CPU s")  # fmt: skip
    for key, name in (("random 1", "1 thread, random"), ("random 2", "2 threads, random"),
                      ("scalar 1", "1 thread, random, lanes=False"),
                      ("sync random", f"SyncVectorEnv({N_ROBOTS}), random")):  # fmt: skip
        wall, ends, per_cpu = ([x[k] for x in r[key]] for k in range(3))
        line(f"  {name:30s} {spread(wall)} {spread(ends)} {spread(per_cpu)}")
    one = [x[0] for x in r["random 1"]]
    one_cpu = [x[2] for x in r["random 1"]]
    two = [x[0] for x in r["random 2"]]
    sync_rate = [x[0] for x in r["sync random"]]
    line(f"  second row: 1 thread, LQR (never falls) {spread(r['lqr 1'])}")
    scalar = [x[0] for x in r["scalar 1"]]
    scalar_cpu = [x[2] for x in r["scalar 1"]]
    lanes = [a / b for a, b in zip(one, scalar, strict=True)]
    lanes_cpu = [a / b for a, b in zip(one_cpu, scalar_cpu, strict=True)]
    line(f"  plant in lanes (default) / scalar step (lanes=False), 1 thread, random: "
         f"{ratio_spread(lanes)} wall, {ratio_spread(lanes_cpu)} per CPU s")  # fmt: skip
    for label, rates in (("wall", one), ("CPU", one_cpu)):
        met = statistics.median(rates) >= 600_000
        line(f"  target >= 600 000 env steps/s on one thread, random, lanes ({label} time): "
             f"{'met' if met else 'NOT met'}")  # fmt: skip
    line("  " + lane_loop_check())
    ratio = [a / b for a, b in zip(one, sync_rate, strict=True)]
    line(f"  1 thread / SyncVectorEnv: {ratio_spread(ratio)}; 1 thread / single env "
         f"(random): {statistics.median(one) / single_rate:.1f}x")  # fmt: skip
    ratio = [b / a for a, b in zip(one, two, strict=True)]
    line(f"  2 threads / 1 thread: {ratio_spread(ratio)}")
    line()


def lane_loop_check() -> str:
    """Compile the lane loop the vector env runs and say whether LLVM vectorised it."""
    from mwip.plant import _lanes

    P0 = BalanceEnv().case.plant.to_array()
    B = np.zeros(_lanes.period_rows(1) * _lanes.LANES)
    B[_lanes.B_P * _lanes.LANES : _lanes.B_ROWS * _lanes.LANES] = np.repeat(P0, _lanes.LANES)
    _lanes.period_lanes(B, 1e-3, 1)  # compiled here: cached code cannot be inspected
    return simd_line(_lanes.period_lanes, "lane loop (mwip.plant._lanes.period_lanes)")


def drive_and_motor() -> None:
    """Drive-v0 and the motor model against Balance-v0, random actions, resets included."""
    cases_env = {
        "BalanceEnv": BalanceEnv(),
        "DriveEnv": DriveEnv(),
        "BalanceEnv, motor model": BalanceEnv(motor="reference-gearmotor"),
        "DriveEnv, motor model": DriveEnv(motor="reference-gearmotor"),
    }
    actions = random_actions(cases_env["BalanceEnv"].action_space, SINGLE_STEPS // 2, seed=3)
    vecs = {
        "BalanceVectorEnv(256)": BalanceVectorEnv(N_ROBOTS, threads=1),
        "DriveVectorEnv(256)": DriveVectorEnv(N_ROBOTS, threads=1),
    }
    vec_actions = random_actions(vecs["BalanceVectorEnv(256)"].action_space, 100, seed=4)
    cases = {name: (lambda e=e: random_run(e, actions)[0]) for name, e in cases_env.items()}
    cases |= {name: (lambda v=v: vector_random(v, vec_actions)[0]) for name, v in vecs.items()}
    r = rounds(cases, lambda fn: fn())
    line("Drive-v0 and the DC-motor model, random actions, resets included (no wrappers):")
    for name in cases_env:
        ratio = [a / b for a, b in zip(r[name], r["BalanceEnv"], strict=True)]
        line(f"  {name:30s} {spread(r[name])} steps/s   {ratio_spread(ratio)} BalanceEnv")
    for name in vecs:
        ratio = [a / b for a, b in zip(r[name], r["BalanceVectorEnv(256)"], strict=True)]
        line(f"  {name:30s} {spread(r[name])} env steps/s   {ratio_spread(ratio)}")
    line()


def main() -> None:
    machine()
    line()
    env = BalanceEnv()
    lqr = make_controller("lqr", env.case, env.protocol)
    gain = lqr.K / env.torque_limit  # action = K y / U, the designed LQR
    rate = single_env(gain)
    vector_env(gain, rate)
    drive_and_motor()
    load = os.getloadavg()
    line(f"load average at end (1/5/15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


if __name__ == "__main__":
    main()
