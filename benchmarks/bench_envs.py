"""Speed of the Gymnasium environments, against references measured in the same run.

- Single env: ``step()`` calls per second of ``gym.make("mwip/Balance-v0")`` against
  Gymnasium's MuJoCo ``InvertedPendulum-v5`` (``gym.make``, both with Gymnasium's default
  wrappers). Only the ``step()`` calls are timed; episodes that end are reset outside the
  timing. Target: >= 3x.
- Vector env: env steps per second of ``BalanceVectorEnv(256)`` on 1 and 2 threads (a
  chunk of robots per thread, each a compiled call without the GIL), the
  robots kept upright by the designed LQR's linear feedback (so the rate is that of the
  stepping, not of resets), against the single env above and ``SyncVectorEnv`` over 256
  single envs. A second line with every robot falling and restarting often (zero torque)
  shows what frequent resets cost, and 4096 robots on 1 and 2 threads where a thread's
  fixed hand-off cost is small next to its chunk. Target: >= 200k env steps/s on 2
  cores.

- Drive-v0 and the motor model: ``step()`` calls per second of ``DriveEnv`` and of
  ``BalanceEnv``/``DriveEnv`` with the DC-motor model (``motor="reference-gearmotor"``),
  against ``BalanceEnv`` in the same run (all without wrappers, the same linear
  feedback on the measurement), and ``DriveVectorEnv(256)`` against
  ``BalanceVectorEnv(256)``.

Run: ``python benchmarks/bench_envs.py`` (needs ``pip install 'gymnasium[mujoco]'``, in
the ``bench`` extra). Takes about a minute.
"""

from __future__ import annotations

import os
import platform
import time

import gymnasium as gym
import numba
import numpy as np

import mwip
import mwip.envs
from mwip.envs import BalanceEnv, BalanceVectorEnv, DriveEnv, DriveVectorEnv
from mwip.sim.protocol import make_controller

N_ROBOTS = 256


def line(text: str = "") -> None:
    print(text, flush=True)


def machine() -> None:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next(r.split(":", 1)[1].strip() for r in f if r.startswith("model name"))
    except (OSError, StopIteration):
        pass
    line(f"machine: {cpu}; {os.cpu_count()} logical CPUs")
    line(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"gymnasium {gym.__version__}, mwip {mwip.__version__}"
    )
    load = os.getloadavg()
    line(f"load average at start (1/5/15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if load[0] > 0.5:
        line(
            "WARNING: other processes are using the CPUs; timings are pessimistic and the "
            "2-thread numbers are not meaningful in this run"
        )


def step_rate(env, action_of, n_steps: int) -> float:
    """step() calls per second; resets happen outside the timed calls."""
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


def vector_rate(vec, action_of, n_steps: int) -> tuple[float, int]:
    """Env steps per second (num_envs per step() call) and the number of episode ends."""
    obs, _ = vec.reset(seed=0)
    ends = 0
    t0 = time.perf_counter()
    for _ in range(n_steps):
        obs, _, terminated, truncated, _ = vec.step(action_of(obs))
        ends += int(terminated.sum() + truncated.sum())
    return vec.num_envs * n_steps / (time.perf_counter() - t0), ends


def main() -> None:
    machine()
    line()
    # --- single env ---------------------------------------------------------------------
    try:
        pendulum = gym.make("InvertedPendulum-v5")
    except Exception as exc:  # noqa: BLE001 - missing mujoco is reported, not fatal
        pendulum = None
        line(f"InvertedPendulum-v5 unavailable ({exc}); pip install 'gymnasium[mujoco]'")
    env = gym.make("mwip/Balance-v0")
    lqr = make_controller("lqr", env.unwrapped.case, env.unwrapped.protocol)
    gain = lqr.K / env.unwrapped.torque_limit  # action = K y / U, the designed LQR

    def feedback(obs):
        return np.clip(gain @ obs, -1.0, 1.0)

    raw = BalanceEnv()
    zero = np.zeros(1, dtype=np.float32)
    cases = {
        "mwip/Balance-v0 (gym.make)": (env, feedback),
        "BalanceEnv, no wrappers": (raw, feedback),
    }
    if pendulum is not None:
        cases["InvertedPendulum-v5 (MuJoCo)"] = (pendulum, lambda o: zero)
    for e, act in cases.values():
        step_rate(e, act, 2000)  # warm: compile / load the cache
    rates = {name: 0.0 for name in cases}
    for _ in range(3):  # interleaved, so a burst of load on the machine hits all alike
        for name, (e, act) in cases.items():
            rates[name] = max(rates[name], step_rate(e, act, 20_000))
    line("single env, step() calls per second (best of 3 interleaved x 20 000, resets not timed):")
    for name, rate in rates.items():
        line(f"  {name:34s} {rate:10.0f}")
    mwip_rate = rates["mwip/Balance-v0 (gym.make)"]
    if pendulum is not None:
        ratio = mwip_rate / rates["InvertedPendulum-v5 (MuJoCo)"]
        line(f"  ratio mwip (gym.make) / InvertedPendulum {ratio:6.1f}x   (target >= 3x)")
    line()

    # --- vector env ----------------------------------------------------------------------
    line(f"vector env, {N_ROBOTS} robots, env steps per second (best of 3 interleaved x 1000):")
    vec_gain = gain.T

    def vec_feedback(obs):
        return np.clip(obs @ vec_gain, -1.0, 1.0)

    vecs = {threads: BalanceVectorEnv(N_ROBOTS, threads=threads) for threads in (1, 2)}
    vec_rates = dict.fromkeys(vecs, 0.0)
    ends = dict.fromkeys(vecs, 0)
    for vec in vecs.values():
        vector_rate(vec, vec_feedback, 50)  # warm
    for _ in range(3):
        for threads, vec in vecs.items():
            rate, n_ends = vector_rate(vec, vec_feedback, 1000)
            vec_rates[threads] = max(vec_rates[threads], rate)
            ends[threads] += n_ends
    for threads, rate in vec_rates.items():
        line(
            f"  BalanceVectorEnv, {threads} thread(s), LQR   {rate:10.0f}"
            f"   (episode ends: {ends[threads]})"
        )
    big = {threads: BalanceVectorEnv(4096, threads=threads) for threads in (1, 2)}
    big_rates = dict.fromkeys(big, 0.0)
    for vec in big.values():
        vector_rate(vec, vec_feedback, 5)  # warm
    for _ in range(3):
        for threads, vec in big.items():
            big_rates[threads] = max(big_rates[threads], vector_rate(vec, vec_feedback, 100)[0])
    line(
        f"  4096 robots, 1 / 2 threads, LQR       {big_rates[1]:10.0f} / {big_rates[2]:.0f}"
        f"   ({big_rates[2] / big_rates[1]:.2f}x)"
    )
    zeros = np.zeros((N_ROBOTS, 2))
    vec = BalanceVectorEnv(N_ROBOTS, threads=1)
    fall_rate, falls = vector_rate(vec, lambda o: zeros, 1000)
    line(f"  BalanceVectorEnv, 1 thread, zero torque  {fall_rate:8.0f}   (episode ends: {falls})")
    sync = gym.vector.SyncVectorEnv([BalanceEnv for _ in range(N_ROBOTS)])
    sync_rate, _ = vector_rate(sync, vec_feedback, 100)
    line(f"  SyncVectorEnv of {N_ROBOTS} BalanceEnv, LQR   {sync_rate:10.0f}")
    top = max(vec_rates.values())
    line(f"  best vector / single env step()     {top / mwip_rate:10.1f}x")
    line(f"  best vector / SyncVectorEnv         {top / sync_rate:10.1f}x")
    line(f"  2 threads / 1 thread                {vec_rates[2] / vec_rates[1]:10.2f}x")
    line(f"  target >= 200 000 env steps/s: {'met' if top >= 200_000 else 'NOT met'}")
    line()
    drive_and_motor(gain)
    load = os.getloadavg()
    line(f"load average at end (1/5/15 min): {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def drive_and_motor(gain: np.ndarray) -> None:
    """Drive-v0 and the motor model against Balance-v0, interleaved in this run."""

    def feedback(obs):  # the measurement only; Drive's command columns are not fed back
        return np.clip(gain @ obs[:5], -1.0, 1.0)

    cases = {
        "BalanceEnv": BalanceEnv(),
        "DriveEnv": DriveEnv(),
        "BalanceEnv, motor model": BalanceEnv(motor="reference-gearmotor"),
        "DriveEnv, motor model": DriveEnv(motor="reference-gearmotor"),
    }
    for e in cases.values():
        step_rate(e, feedback, 2000)  # warm
    rates = dict.fromkeys(cases, 0.0)
    for _ in range(3):
        for name, e in cases.items():
            rates[name] = max(rates[name], step_rate(e, feedback, 20_000))
    line("Drive-v0 and the DC-motor model, step() calls per second (no wrappers, best of 3):")
    ref = rates["BalanceEnv"]
    for name, rate in rates.items():
        line(f"  {name:34s} {rate:10.0f}   ({rate / ref:.2f}x BalanceEnv)")
    vec_gain = gain.T

    def vec_feedback(obs):
        return np.clip(obs[:, :5] @ vec_gain, -1.0, 1.0)

    vecs = {
        "BalanceVectorEnv": BalanceVectorEnv(N_ROBOTS, threads=1),
        "DriveVectorEnv": DriveVectorEnv(N_ROBOTS, threads=1),
    }
    for vec in vecs.values():
        vector_rate(vec, vec_feedback, 50)  # warm
    vec_rates = dict.fromkeys(vecs, 0.0)
    for _ in range(3):
        for name, vec in vecs.items():
            vec_rates[name] = max(vec_rates[name], vector_rate(vec, vec_feedback, 1000)[0])
    ref = vec_rates["BalanceVectorEnv"]
    for name, rate in vec_rates.items():
        line(f"  {name}({N_ROBOTS}), 1 thread {rate:14.0f}   ({rate / ref:.2f}x BalanceVectorEnv)")


if __name__ == "__main__":
    main()
