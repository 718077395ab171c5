"""The Gymnasium environments: the simulator's numbers, determinism, the vector env."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip(
    "gymnasium", reason="needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
)

import mwip  # noqa: E402
from _env_helpers import Replay, lockstep, run_policy  # noqa: E402
from mwip.control import ZeroController  # noqa: E402
from mwip.control.catalog import CONTROLLERS  # noqa: E402
from mwip.envs import BalanceEnv, BalanceVectorEnv, ControllerPolicy, DriveVectorEnv  # noqa: E402
from mwip.errors import ParameterError  # noqa: E402
from mwip.sim.inputs import loop_inputs  # noqa: E402
from mwip.studies.montecarlo import draw_run  # noqa: E402

# A power-of-two limit makes a * U exact, so the policy's actions give the controller's
# torques bit for bit; the protocol's 1.5 N m is tested to round-off.
EXACT_LIMIT = 2.0


def protocol(**changes):
    return mwip.paper_protocol().replace(**changes)


# --------------------------------------------------------------------------------------
# Registration and the Gymnasium checks


def test_registered_on_import_and_made_by_gymnasium():
    env = gym.make("mwip/Balance-v0")
    assert isinstance(env.unwrapped, BalanceEnv)
    vec = gym.make_vec("mwip/Balance-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, BalanceVectorEnv) and vec.num_envs == 3


def test_passes_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        # The only warnings: the observation Box is unbounded (Gaussian sensor noise).
        warnings.filterwarnings("error")
        warnings.filterwarnings("ignore", message=".*infinity")
        check_env(gym.make("mwip/Balance-v0", render_mode="rgb_array").unwrapped)
        check_env(gym.make("mwip/Balance-v0", randomize=True, slope_range_deg=5.0).unwrapped)


def test_import_mwip_does_not_load_gymnasium_and_envs_do_not_load_pyplot():
    code = "import sys, mwip; assert not {'gymnasium', 'mwip.envs'} & set(sys.modules)"
    subprocess.run([sys.executable, "-c", code], check=True)
    code = "import sys, mwip.envs; assert 'matplotlib.pyplot' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_human_render_mode_runs_headless():
    code = (
        "import warnings, numpy as np, gymnasium as gym, mwip.envs\n"
        "warnings.simplefilter('ignore')\n"
        "env = gym.make('mwip/Balance-v0', render_mode='human')\n"
        "env.reset(seed=0)\n"
        "assert env.step(np.zeros(2))[0].shape == (5,) and env.render() is None\n"
        "env.close()\n"
    )
    env = {**os.environ, "MPLBACKEND": "Agg"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)


def test_vector_env_takes_the_single_envs_keywords():
    single = set(BalanceEnv.__init__.__kwdefaults__)
    assert single <= set(BalanceVectorEnv.__init__.__kwdefaults__)


# --------------------------------------------------------------------------------------
# The simulator's numbers


@pytest.mark.parametrize("case", ["case0", "case1", "case2"])
def test_dscndo_through_the_adapter_is_simulate_bit_for_bit(case):
    """A whole protocol run (2000 steps, pushes, noise, quantised encoders)."""
    env = BalanceEnv(case=case, protocol=protocol(torque_limit=EXACT_LIMIT))
    policy = ControllerPolicy.from_name("dscndo", env)
    obs, actions, _, info = run_policy(env, policy, seed=7)
    assert info["status"] == "completed" and len(actions) == 2000
    result = mwip.simulate(policy.controller, env.scenario)
    assert result.success
    assert np.array_equal(obs[:-1], result.measurement)
    assert np.array_equal(actions * EXACT_LIMIT, result.torque)
    assert np.array_equal(env.state, result.state[-1])


def test_dscndo_at_the_protocols_limit_matches_simulate_to_round_off():
    env = BalanceEnv(case="case2")  # 1.5 N m: u / U * U can miss u by one ulp
    policy = ControllerPolicy.from_name("dscndo", env)
    obs, actions, _, _ = run_policy(env, policy, seed=3)
    result = mwip.simulate(policy.controller, env.scenario)
    assert np.max(np.abs(obs[:-1] - result.measurement)) < 1e-12
    assert np.max(np.abs(actions * env.torque_limit - result.torque)) < 1e-12
    assert np.max(np.abs(env.state - result.state[-1])) < 1e-11


def test_any_actions_replayed_in_simulate_give_the_same_trajectory():
    """Same seed and actions: random torques with an actuation delay, clipped at the limit."""
    env = BalanceEnv(case="case2", protocol=protocol(actuation_delay=0.002))
    policy = ControllerPolicy.from_name("dsc", env)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    actions = []
    for _ in range(400):
        a = policy(obs) + rng.normal(0.0, 0.5, 2)  # partly beyond [-1, 1]
        actions.append(a)
        obs, _, terminated, _, _ = env.step(a)
        assert not terminated
    torques = np.clip(np.array(actions), -1.0, 1.0) * env.torque_limit
    result = mwip.simulate(Replay(torques), env.scenario.replace(duration=400 * 0.005))
    assert np.array_equal(result.state[-1], env.state)
    assert np.array_equal(result.torque, torques)


def test_without_the_motor_model_the_env_is_what_it_was_bit_for_bit():
    """tests/data/envs_balance_golden.npz was recorded by the env before the motor model
    and Drive-v0 (tests/data/envs_golden.py): random actions, falls, resets."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "data"))
    try:
        import envs_golden
    finally:
        sys.path.pop(0)
    stored = np.load(Path(__file__).parents[1] / "data" / "envs_balance_golden.npz")
    now = envs_golden.record()
    assert sorted(now) == sorted(stored.files)
    for key in stored.files:
        assert np.array_equal(now[key], stored[key]), key


def test_fall_terminates_where_simulate_says_the_robot_fell():
    env = BalanceEnv()
    obs, _ = env.reset(seed=0)
    n, terminated = 0, False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        n += 1
        assert not truncated
    result = mwip.simulate(ZeroController(), env.scenario)
    assert result.fell and info["status"] == "fell"
    assert n == len(result.torque)
    assert np.array_equal(env.state, result.state[-1])
    with pytest.raises(ParameterError, match="call reset"):
        env.step(np.zeros(2))


@pytest.mark.parametrize("proto", ["paper", "asbuilt"])
def test_noise_drawn_in_the_step_is_the_simulators_stream(proto):
    """The compiled step draws each observation's noise (and IMU normals) as it goes:
    row k is row k of NoiseStream's (IMUNoiseStream's) table, the rows simulate draws,
    extended by the row of the observation after the last step."""
    from mwip.sim.inputs import IMUNoiseStream, NoiseStream
    from mwip.sim.protocol import asbuilt_protocol

    env = BalanceEnv(protocol=asbuilt_protocol() if proto == "asbuilt" else None)
    policy = ControllerPolicy.from_name("lqr", env)
    obs, _ = env.reset(seed=12)
    steps = 150
    noise, imu = [env._robots.noise[0, 0].copy()], [env._robots.imu_noise[0].copy()]
    for _ in range(steps):
        obs, _, terminated, _, _ = env.step(policy(obs))
        assert not terminated
        noise.append(env._robots.noise[0, 0].copy())
        imu.append(env._robots.imu_noise[0].copy())
    assert np.array_equal(noise, NoiseStream(env.scenario).take(steps + 1))
    expected = IMUNoiseStream(env.scenario).take(steps + 1)
    assert np.array_equal(np.concatenate(imu), expected)
    assert expected.shape == ((steps + 1, 9) if proto == "asbuilt" else (0, 9))
    with_loop = loop_inputs(env.scenario.replace(duration=steps * env.sampling_period))
    assert np.array_equal(noise[:-1], with_loop.noise)


def test_reward_is_the_documented_formula():
    env = BalanceEnv(case="case2")
    policy = ControllerPolicy.from_name("dscndo", env)
    _, actions, rewards, _ = run_policy(env, policy, seed=2)
    result = mwip.simulate(policy.controller, env.scenario)
    s, start = result.state[1:], result.state[0]
    tilt = np.minimum(np.abs(s[:, 1]) / 0.2, 1.0)
    drift = np.minimum(np.hypot(s[:, 6] - start[6], s[:, 7] - start[7]) / 1.0, 1.0)
    yaw = np.minimum(np.abs(s[:, 2]) / 0.5, 1.0)
    effort = np.sum(actions**2, axis=1) / 2.0
    expected = 1.0 - 0.4 * tilt**2 - 0.3 * drift**2 - 0.2 * yaw**2 - 0.1 * effort
    assert np.max(np.abs(rewards - expected)) < 1e-9
    assert np.all((rewards >= 0.0) & (rewards <= 1.0))
    # On the slope DSCNDO rolls away, so the drift penalty dominates its return.
    assert drift[-1] == 1.0 and 0.6 * len(rewards) < rewards.sum() < 0.85 * len(rewards)


# --------------------------------------------------------------------------------------
# Seeds, options, domain randomisation


def test_reset_seed_reproduces_the_episode():
    def episode(seed):
        env = BalanceEnv(randomize=True, slope_range_deg=5.0)
        rng = np.random.default_rng(5)
        out = [env.reset(seed=seed)[0]]
        for _ in range(300):
            obs, reward, terminated, truncated, _ = env.step(rng.uniform(-0.2, 0.2, 2))
            out.append(np.append(obs, reward))
            if terminated or truncated:
                out.append(env.reset()[0])
        return out, env.scenario

    a, sa = episode(42)
    b, sb = episode(42)
    c, _ = episode(43)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert sa.params == sb.params and sa.seed == sb.seed
    assert not np.array_equal(a[0], c[0])


def test_run_option_is_the_monte_carlo_draw():
    env = BalanceEnv(slope_range_deg=5.0)
    _, info = env.reset(options={"run": 17})
    draw = draw_run(17, seed=0, perturb=0.2, slope_range=5.0)
    expected = draw.scenario(mwip.paper_protocol())
    assert env.scenario == expected
    assert info == {"run": 17, "noise_seed": draw.noise_seed, "slope": draw.slope}


def test_dscndo_in_the_env_gives_the_monte_carlo_tables_numbers():
    from mwip.studies import montecarlo

    env = BalanceEnv(slope_range_deg=5.0)
    policy = ControllerPolicy.from_name("dscndo", env)
    spec = montecarlo.MonteCarloSpec(n=3, controllers=("dscndo",), slope_range=5.0)
    table = montecarlo.run(spec, execution=montecarlo.Execution(workers=1))
    for run in range(3):
        obs, _ = env.reset(options={"run": run})
        theta = [env.state[1]]
        policy.reset()
        done = False
        while not done:
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            theta.append(env.state[1])
            done = terminated or truncated
        rms = math.sqrt(np.mean(np.square(theta)))
        assert rms == pytest.approx(table["rms_tilt_rad"][run], rel=1e-9)


def test_options_slope_and_sensors_change_the_episode():
    env = BalanceEnv()
    env.reset(seed=0, options={"slope": 0.05, "sensors": mwip.SensorModel.ideal()})
    assert env.scenario.slope == 0.05 and env.scenario.sensors.is_ideal
    obs, _ = env.reset(seed=0, options={"noise_seed": 1, "sensors": mwip.SensorModel.ideal()})
    assert obs[0] == 0.05 and obs[3] == 0.0  # exact tilt and yaw without noise
    env.reset(seed=0)
    assert env.scenario.slope == 0.0 and env.scenario.sensors == mwip.SensorModel()


# --------------------------------------------------------------------------------------
# The vector env


@pytest.mark.parametrize("threads", [None, 1, 3])
def test_vector_env_equals_sync_vector_env_of_single_envs(threads):
    n = 5
    kw = {"randomize": True, "slope_range_deg": 5.0}
    vec = BalanceVectorEnv(n, threads=threads, lanes=False, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: BalanceEnv(**kw) for _ in range(n)])

    def fell_is_reported(out):
        if out[2].any():
            assert list(out[4]["status"][out[2]]) == ["fell"] * int(out[2].sum())

    (i1, i2), ends = lockstep(vec, sync, seed=3, steps=300, spread=0.4, check=fell_is_reported)
    assert np.array_equal(i1["run"], i2["run"])
    assert ends >= 5
    assert np.array_equal(vec.states, np.array([e.unwrapped.state for e in sync.envs]))


def test_vector_env_truncates_with_the_protocol_and_autoresets():
    n = 3
    vec = BalanceVectorEnv(n, protocol=protocol(duration=0.05))  # 10 steps
    first, _ = vec.reset(seed=0)
    for _ in range(9):
        _, _, terminated, truncated, info = vec.step(np.zeros((n, 2)))
        assert not (terminated.any() or truncated.any()) and info == {}
    _, _, terminated, truncated, info = vec.step(np.zeros((n, 2)))
    assert truncated.all() and not terminated.any()
    assert list(info["status"]) == ["completed"] * n
    # The next step resets: its action is ignored, reward 0, a new episode's first obs.
    obs, reward, terminated, truncated, _ = vec.step(np.ones((n, 2)))
    assert np.all(reward == 0.0) and not (terminated.any() or truncated.any())
    assert np.all(vec.states[:, 1] == 0.05) and np.all(vec.states[:, 3] == 0.0)
    assert not np.array_equal(obs, first)  # new noise seeds


def test_vector_env_reset_mask_resets_only_those_robots():
    vec = BalanceVectorEnv(3)
    vec.reset(seed=0)
    vec.step(np.full((3, 2), 0.1))
    before = vec.states
    vec.reset(options={"reset_mask": np.array([False, True, False])})
    after = vec.states
    assert np.array_equal(before[[0, 2]], after[[0, 2]])
    assert after[1, 1] == 0.05 and after[1, 3] == 0.0


# --------------------------------------------------------------------------------------
# Policies, rendering, bad input


@pytest.mark.parametrize("name", CONTROLLERS)
def test_every_catalogue_controller_acts_in_the_env(name):
    env = gym.make("mwip/Balance-v0")
    policy = ControllerPolicy.from_name(name, env)
    _, actions, rewards, _ = run_policy(env, policy, seed=0, max_steps=300)
    assert len(actions) == 300  # no controller falls in the first 1.5 s of case 0
    assert np.all(np.abs(actions) <= 1.0)
    assert 0.5 * 300 < rewards.sum() <= 300


def test_policy_predict_follows_stable_baselines3():
    vec = BalanceVectorEnv(2)
    policy = ControllerPolicy.from_name("dscndo", vec)
    obs, _ = vec.reset(seed=0)
    action, state = policy.predict(obs, None, np.array([True, True]))
    assert action.shape == (2, 2) and state is None
    one = ControllerPolicy.from_name("dscndo", vec)
    assert np.array_equal(one(obs[1]), action[1])


def test_rgb_frame_shows_the_tilt():
    env = BalanceEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (320, 480, 3) and frame.dtype == np.uint8

    def body_side(theta):
        state = np.zeros(8)
        state[1] = theta
        img = mwip.envs._render.frame(state, mwip.RobotParams.reference(), 0.0).astype(int)
        blue = (img[..., 2] > 150) & (img[..., 0] < 100)  # the body rod (tab:blue)
        cols = np.nonzero(blue)[1]
        return cols.mean() - img.shape[1] / 2  # the axle is at the centre

    assert body_side(0.4) > 10 and body_side(-0.4) < -10  # forward lean draws to the right
    assert abs(body_side(0.0)) < 3


def test_bad_input_is_refused_with_the_field_named():
    env = BalanceEnv()
    with pytest.raises(ParameterError, match="call reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    with pytest.raises(ParameterError, match="unknown; allowed: run, slope"):
        env.reset(options={"slop": 0.1})
    env.reset(seed=0)
    state = env.state
    with pytest.raises(ParameterError, match="finite"):
        env.step(np.array([np.nan, 0.0]))
    assert np.array_equal(env.state, state)  # nothing was stepped
    with pytest.raises(ParameterError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ParameterError, match="run = -1"):
        env.reset(options={"run": -1})
    with pytest.raises(ParameterError, match="torque_limit"):
        BalanceEnv(protocol=protocol(torque_limit=math.inf))
    with pytest.raises(ParameterError, match="perturb = 1.5"):
        BalanceEnv(randomize=True, perturb=1.5)
    with pytest.raises(ParameterError, match="slope_range_deg = 95"):
        BalanceEnv(slope_range_deg=95)
    own_robot = mwip.sim.protocol.protocol_from_dict({"robot": {"mb": 1.6}})
    assert BalanceEnv(protocol=own_robot).case.plant.mb == 1.6  # the protocol's robot
    with pytest.raises(ParameterError, match=r"\[robot\]"):
        BalanceEnv(protocol=own_robot, randomize=True)
    with pytest.raises(ParameterError, match="num_envs"):
        BalanceVectorEnv(0)
    with pytest.raises(ParameterError, match="render_mode"):
        BalanceEnv(render_mode="ascii")
    vec = BalanceVectorEnv(2)
    vec.reset(seed=0)
    with pytest.raises(ParameterError, match=r"actions\[1\]"):
        vec.step(np.array([[0.0, 0.0], [np.inf, 0.0]]))


@pytest.mark.slow
def test_ppo_example_smoke_runs(tmp_path):
    pytest.importorskip(
        "stable_baselines3",
        reason="needs stable-baselines3: pip install torch==2.13.0 'mwip[rl-train]'",
    )
    example = Path(__file__).parents[2] / "examples" / "train_ppo.py"
    out = subprocess.run(
        [sys.executable, str(example), "--timesteps", "512", "--runs", "1", "--envs", "2"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    diff = float(out.stdout.split("max |RMS tilt difference| = ")[1].split()[0])
    assert diff < 1e-12
    assert "| DSCNDO | 1 | 0 |" in out.stdout and "| PPO (512 steps) | 1 |" in out.stdout


def test_baseline_example_prints_each_controllers_return():
    example = Path(__file__).parents[2] / "examples" / "env_baseline.py"
    out = subprocess.run(
        [sys.executable, str(example), "--seeds", "1", "--runs", "1"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    rows = {r.split("|")[1].strip(): r for r in out.stdout.splitlines() if r.startswith("| ")}
    dscndo = float(rows["DSCNDO"].split("|")[2].split()[0])
    # Case 0 with noise seed 0, recomputed here through the env directly.
    env = BalanceEnv()
    policy = ControllerPolicy.from_name("dscndo", env)
    _, _, rewards, _ = run_policy(env, policy, seed=0)
    assert dscndo == pytest.approx(rewards.sum(), abs=0.06)
    assert 1500 < dscndo < 2000


def test_vector_env_refuses_what_cannot_fit_or_reset_in_time(monkeypatch):
    """Too many robots are refused in one line, before their arrays are allocated."""
    from mwip.envs.vector import MAX_NUM_ENVS
    from mwip.errors import ResourceError

    with pytest.raises(
        ResourceError, match=rf"num_envs = {MAX_NUM_ENVS + 1}: .* at most num_envs = {MAX_NUM_ENVS}"
    ):
        BalanceVectorEnv(MAX_NUM_ENVS + 1)
    monkeypatch.setenv("MWIP_MAX_MEMORY", str(10**8))
    with pytest.raises(
        ResourceError, match=r"num_envs = 3000: .* GiB .* at most num_envs = 2[5-7]\d\d$"
    ):
        DriveVectorEnv(3000)  # its command table: 2001 rows of 2 per robot
    monkeypatch.setenv("MWIP_MAX_MEMORY", str(10**7))
    with pytest.raises(
        ResourceError, match=r"num_envs = 5000: .* GiB .* at most num_envs = 1\d\d\d$"
    ):
        BalanceVectorEnv(5000)
    with pytest.raises(ResourceError, match=r"num_envs = 1000000: .* GiB"):
        BalanceVectorEnv(10**6)
    monkeypatch.delenv("MWIP_MAX_MEMORY")
    # The estimate covers what the robots really hold.
    for vec in (BalanceVectorEnv(3), DriveVectorEnv(3)):
        vec.reset(seed=0)
        r = vec._robots
        held = sum(getattr(r, k).nbytes for k in ("P", "K", "X", "W", "G", "noise",
                                                  "imu_noise", "command", "obs"))  # fmt: skip
        assert held / 3 <= vec._episodes.robot_bytes() <= held / 3 + 8192


@pytest.mark.parametrize(
    ("action", "words"),
    [
        (np.array([0.1 + 0.2j, 0.0]), "is complex"),
        ([0.1j, 0.0], "is complex"),
        (np.array([True, False]), "is boolean"),
        (["0.1", "0.2"], "is text"),
        ([0.1, None], "dtype object"),
        ([0.1, 0.2, 0.3], "has shape (3,)"),
        (0.5, "has shape ()"),
        ([math.nan, 0.0], "is not finite"),
        ([0.0, -math.inf], "is not finite"),
    ],
)
def test_actions_that_are_not_two_finite_real_numbers_are_refused(action, words):
    allowed = "finite real numbers [u_r, u_l], fractions of the torque limit"
    env = BalanceEnv()
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused, not accepted with a ComplexWarning
        with pytest.raises(ParameterError, match=r"^action") as err:
            env.step(action)
    assert words in str(err.value) and allowed in str(err.value)
    assert env.step([0.25, 0.25])[0].shape == env.observation_space.shape  # still usable
    vec = BalanceVectorEnv(2)
    vec.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ParameterError, match=r"^actions") as err:
            vec.step([action, action])
    assert "2 x 2 finite real numbers" in str(err.value)
