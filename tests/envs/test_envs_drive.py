"""mwip/Drive-v0 and the DC-motor actuator model of the environments: the simulator's
numbers, determinism, the command distribution, motor randomisation, the vector env."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

gym = pytest.importorskip(
    "gymnasium", reason="needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
)

import mwip  # noqa: E402
from _env_helpers import Replay, lockstep, run_policy  # noqa: E402
from mwip.control.motor_drive import VoltageDrive  # noqa: E402
from mwip.envs import (  # noqa: E402
    MOTOR_SPREAD_KEYS,
    BalanceEnv,
    CommandDistribution,
    ControllerPolicy,
    DriveEnv,
    DriveVectorEnv,
)  # noqa: E402
from mwip.errors import ParameterError  # noqa: E402
from mwip.plant.robots import get_robot  # noqa: E402
from mwip.sim.profiles import CommandProfile  # noqa: E402
from mwip.sim.protocol import asbuilt_protocol  # noqa: E402

# A power-of-two limit makes a * U exact, so the policy's actions give the controller's
# torques bit for bit (tests/envs/test_envs.py says why).
EXACT_LIMIT = 2.0
SPREAD = {"resistance": 0.2, "torque_constant": 0.1, "coulomb_friction": 0.5,
          "supply_voltage": 0.1}  # fmt: skip


def exact(protocol=None):
    return (protocol or mwip.paper_protocol()).replace(torque_limit=EXACT_LIMIT)


# --------------------------------------------------------------------------------------
# Registration and the Gymnasium checks


def test_drive_is_registered_and_made_by_gymnasium():
    env = gym.make("mwip/Drive-v0")
    assert isinstance(env.unwrapped, DriveEnv)
    assert env.observation_space.shape == (7,) and env.action_space.shape == (2,)
    vec = gym.make_vec("mwip/Drive-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(vec.unwrapped, DriveVectorEnv) and vec.num_envs == 3
    assert vec.unwrapped.single_observation_space.shape == (7,)


def test_drive_and_the_motor_model_pass_gymnasiums_env_checker():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        # The only warnings: the observation Box is unbounded (Gaussian sensor noise).
        warnings.filterwarnings("error")
        warnings.filterwarnings("ignore", message=".*infinity")
        check_env(gym.make("mwip/Drive-v0", render_mode="rgb_array").unwrapped)
        check_env(gym.make("mwip/Drive-v0", randomize=True, slope_range_deg=5.0,
                           motor="reference-gearmotor", motor_spread=SPREAD).unwrapped)  # fmt: skip
        check_env(gym.make("mwip/Balance-v0", motor="reference-gearmotor",
                           motor_spread=SPREAD).unwrapped)  # fmt: skip


def test_drive_vector_env_takes_the_single_envs_keywords():
    from mwip.envs import BalanceVectorEnv

    assert set(DriveEnv.__init__.__kwdefaults__) == {"commands"}
    assert set(DriveVectorEnv.__init__.__kwdefaults__) == {"commands"}
    single = set(BalanceEnv.__init__.__kwdefaults__)
    assert {"motor", "motor_spread"} <= single <= set(BalanceVectorEnv.__init__.__kwdefaults__)


# --------------------------------------------------------------------------------------
# The simulator's numbers


@pytest.mark.parametrize("name", ["dscndo-drive", "lqi"])
def test_tracking_controllers_through_the_adapter_are_simulate_bit_for_bit(name):
    """A whole protocol run with a random command: the policy hands the observation's
    command to the controller, simulate hands the scenario's."""
    env = DriveEnv(protocol=exact())
    policy = ControllerPolicy.from_name(name, env)
    obs, actions, _, info = run_policy(env, policy, seed=4)
    assert info["status"] == "completed" and len(actions) == 2000
    command = env.scenario.command
    assert isinstance(command, CommandProfile) and not command.is_zero
    t = np.arange(2001) * env.sampling_period
    assert np.array_equal(obs[:, 5:], command.sample(t))  # the command of each instant
    result = mwip.simulate(policy.controller, env.scenario)
    assert result.success
    assert np.array_equal(obs[:-1, :5], result.measurement)
    assert np.array_equal(actions * EXACT_LIMIT, result.torque)
    assert np.array_equal(env.state, result.state[-1])


def test_tracking_controller_follows_the_command_and_plain_dscndo_does_not():
    env = DriveEnv()
    rewards = {}
    for name in ("dscndo-drive", "dscndo"):
        policy = ControllerPolicy.from_name(name, env)
        _, _, r, info = run_policy(env, policy, seed=0)
        assert info["status"] == "completed"
        rewards[name] = r.sum()
    assert rewards["dscndo-drive"] > rewards["dscndo"] + 100


def test_drive_reward_is_the_documented_formula():
    env = DriveEnv(case="case1")
    policy = ControllerPolicy.from_name("dscndo-drive", env)
    _, actions, rewards, _ = run_policy(env, policy, seed=2)
    result = mwip.simulate(policy.controller, env.scenario)
    s = result.state[1:]
    cmd = env.scenario.command.sample(result.time[1:])
    speed = np.minimum(np.abs(result.forward_speed[1:] - cmd[:, 0]) / 0.5, 1.0)
    turn = np.minimum(np.abs(s[:, 5] - cmd[:, 1]) / 1.0, 1.0)
    tilt = np.minimum(np.abs(s[:, 1]) / 0.2, 1.0)
    effort = np.sum(actions**2, axis=1) / 2.0
    expected = 1.0 - 0.35 * speed**2 - 0.25 * turn**2 - 0.3 * tilt**2 - 0.1 * effort
    assert np.max(np.abs(rewards - expected)) < 1e-9
    assert np.all((rewards >= 0.0) & (rewards <= 1.0))


def test_random_actions_with_motors_and_imu_replayed_in_simulate():
    """The robot as built (motors, IMU with Kalman tilt, motor encoders), randomised
    motor, an actuation delay and a command: replaying the env's actions through the
    firmware's conversion gives the env's trajectory and observations bit for bit."""
    proto = exact(asbuilt_protocol()).replace(actuation_delay=0.002)
    env = DriveEnv(protocol=proto, motor_spread=SPREAD)
    policy = ControllerPolicy.from_name("dscndo-drive", env)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=1)
    observations, actions = [obs], []
    for _ in range(400):
        a = policy(obs) + rng.normal(0.0, 0.3, 2)  # partly beyond [-1, 1]
        actions.append(a)
        obs, _, terminated, _, _ = env.step(a)
        observations.append(obs)
        assert not terminated
    assert env.scenario.motor != proto.motor and env.scenario.imu is not None
    torques = np.clip(np.array(actions), -1.0, 1.0) * env.torque_limit
    replay = VoltageDrive(Replay(torques), env.motor_nominal)
    result = mwip.simulate(replay, env.scenario.replace(duration=400 * 0.005))
    assert np.array_equal(result.state[-1], env.state)
    assert np.array_equal(result.measurement, np.array(observations)[:-1, :5])
    assert np.array_equal(result.torque, torques)


@pytest.mark.parametrize("env_class", [BalanceEnv, DriveEnv])
def test_motor_model_through_the_adapter_is_simulate_with_the_firmware_bit_for_bit(env_class):
    env = env_class(protocol=exact(), motor="reference-gearmotor", motor_spread=SPREAD)
    name = "dscndo" if env_class is BalanceEnv else "dscndo-drive"
    policy = ControllerPolicy.from_name(name, env)
    obs, actions, _, info = run_policy(env, policy, seed=9)
    assert info["status"] == "completed"
    preset = get_robot("reference-gearmotor")
    assert env.motor_nominal == preset.motor
    assert env.scenario.params.gear_ratio == preset.params.gear_ratio == 30.0
    assert env.scenario.params.rotor_inertia == preset.params.rotor_inertia
    result = mwip.simulate(env.protocol.motor_drive(policy.controller), env.scenario)
    assert result.success and set(result.aux) >= {"duty_r", "current_r"}
    assert np.array_equal(obs[:-1, :5], result.measurement)
    assert np.array_equal(actions * EXACT_LIMIT, result.torque)
    assert np.array_equal(env.state, result.state[-1])


# --------------------------------------------------------------------------------------
# Seeds, the command distribution, motor randomisation


def episode(env_factory, seed, steps=300):
    env = env_factory()
    rng = np.random.default_rng(5)
    out = [env.reset(seed=seed)[0]]
    scenarios = [env.scenario]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-0.2, 0.2, 2))
        out.append(np.append(obs, reward))
        if terminated or truncated:
            out.append(env.reset()[0])
            scenarios.append(env.scenario)
    return out, scenarios


def test_reset_seed_reproduces_the_drive_episode_command_and_motor():
    def factory():
        return DriveEnv(randomize=True, slope_range_deg=5.0, motor="reference-gearmotor",
                        motor_spread=SPREAD)  # fmt: skip

    a, sa = episode(factory, 42)
    b, sb = episode(factory, 42)
    c, sc = episode(factory, 43)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert sa == sb  # robot, noise seed, motor and command
    assert sc[0].command != sa[0].command and sc[0].motor != sa[0].motor
    assert sc[0].params != sa[0].params


def test_command_distribution_draws_within_its_bounds():
    dist = CommandDistribution(max_speed_m_per_s=0.8, max_yaw_rate_rad_per_s=2.0,
                               hold_s=(0.5, 1.5), ramp_s=0.25)  # fmt: skip
    rng = np.random.default_rng(0)
    for _ in range(20):
        profile = dist.draw(rng, 10.0)
        assert profile.time_s[0] == 0.0 and profile.end_time >= 10.0
        assert profile.speed_m_per_s[0] == 0.0 and profile.yaw_rate_rad_per_s[0] == 0.0
        assert max(map(abs, profile.speed_m_per_s)) <= 0.8
        assert max(map(abs, profile.yaw_rate_rad_per_s)) <= 2.0
        knots = np.diff(profile.time_s)
        assert np.allclose(knots[0::2], 0.25)  # ramps
        assert np.all((knots[1::2] >= 0.5) & (knots[1::2] <= 1.5))  # holds
    env = DriveEnv(commands=dist)
    env.reset(seed=0)
    assert env.commands == dist
    v = env.scenario.command.sample(np.arange(2001) * env.sampling_period)
    assert 0.1 < np.max(np.abs(v[:, 0])) <= 0.8 and 0.1 < np.max(np.abs(v[:, 1])) <= 2.0


def test_reset_option_command_is_the_episodes_command():
    env = DriveEnv()
    profile = CommandProfile.from_segments([("ramp", 1.0, 0.3, 0.5), ("hold", 9.0, None, None)])
    obs, _ = env.reset(seed=0, options={"command": profile})
    assert env.scenario.command == profile and np.array_equal(obs[5:], [0.0, 0.0])
    policy = ControllerPolicy.from_name("dscndo-drive", env)
    for _ in range(100):
        obs, *_ = env.step(policy(obs))
    assert obs[5:] == pytest.approx([0.15, 0.25])  # at t = 0.5 s, half way up the ramp
    with pytest.raises(ParameterError, match="unknown; allowed: run, slope"):
        BalanceEnv().reset(options={"command": profile})  # Balance holds position


def test_motor_spread_draws_each_parameter_in_its_range():
    env = BalanceEnv(motor="reference-gearmotor", motor_spread=SPREAD)
    nominal = env.motor_nominal
    ratios = {k: [] for k in MOTOR_SPREAD_KEYS}
    for seed in range(200):
        env.reset(seed=seed)
        m = env.scenario.motor
        for k in MOTOR_SPREAD_KEYS:
            ratios[k].append(getattr(m, k) / getattr(nominal, k))
        assert m.back_emf_constant / nominal.back_emf_constant == pytest.approx(
            m.torque_constant / nominal.torque_constant, rel=1e-14
        )
        assert m.inductance == nominal.inductance and m.gear_efficiency == nominal.gear_efficiency
    for k, f in SPREAD.items():
        r = np.array(ratios[k])
        assert np.all((r >= 1 - f) & (r <= 1 + f)), k
        assert r.min() < 1 - 0.8 * f and r.max() > 1 + 0.8 * f, k  # the range is used
    only_r = BalanceEnv(motor="reference-gearmotor", motor_spread={"resistance": 0.1})
    only_r.reset(seed=0)
    m = only_r.scenario.motor
    assert m.resistance != nominal.resistance
    assert m.replace(resistance=nominal.resistance) == nominal


def test_motor_given_as_motor_params_uses_the_protocols_gear():
    motor = get_robot("nxtway-gs").motor
    env = BalanceEnv(motor=motor)
    env.reset(seed=0)
    assert env.scenario.motor == env.motor_nominal == motor
    assert env.scenario.params.gear_ratio == 1.0  # the paper protocol's (none set)


def test_bad_motor_and_command_options_are_refused_in_one_line():
    cases = [
        (lambda: BalanceEnv(motor_spread={"resistance": 0.1}), "motor_spread needs the motor"),
        (lambda: BalanceEnv(motor="reference", motor_spread=None), "unknown robot 'reference'"),
        (lambda: BalanceEnv(motor=3.0), "motor must be a MotorParams"),
        (lambda: BalanceEnv(motor="nxtway-gs", motor_spread={"inductance": 0.1}),
         "motor_spread key"),
        (lambda: BalanceEnv(motor="nxtway-gs", motor_spread={"resistance": 0.7}),
         r"motor_spread\['resistance'\] = 0.7: must lie in \[0, 0.5\]"),
        (lambda: BalanceEnv(motor="nxtway-gs", motor_spread=[0.1]), "must be a dict"),
        (lambda: CommandDistribution(max_speed_m_per_s=-1.0),
         "CommandDistribution.max_speed_m_per_s = -1.0"),
        (lambda: CommandDistribution(max_yaw_rate_rad_per_s=math.nan),
         "CommandDistribution.max_yaw_rate_rad_per_s = nan"),
        (lambda: CommandDistribution(hold_s=(2.0, 1.0)), r"CommandDistribution.hold_s\[1\] = 1.0"),
        (lambda: CommandDistribution(hold_s=(0.0, 1.0)), r"CommandDistribution.hold_s\[0\] = 0.0"),
        (lambda: CommandDistribution(hold_s=1.0), "CommandDistribution.hold_s = 1.0"),
        (lambda: CommandDistribution(ramp_s="fast"), "CommandDistribution.ramp_s = 'fast'"),
        (lambda: DriveEnv(commands={"max_speed": 1.0}), "commands must be a CommandDistribution"),
        (lambda: DriveEnv().reset(options={"command": [0.5, 0.0]}),
         "reset option command must be a CommandProfile"),
        (lambda: DriveEnv(sensors=mwip.SensorModel(sampling_jitter=1e-4)),
         "sensors.sampling_jitter = 0.0001"),
        (lambda: BalanceEnv().reset(options={"sensors": mwip.SensorModel(sampling_jitter=1e-4)}),
         "reset option sensors.sampling_jitter"),
    ]  # fmt: skip
    for make, message in cases:
        with pytest.raises(ParameterError, match=message) as err:
            make()
        assert "\n" not in str(err.value)


# --------------------------------------------------------------------------------------
# The vector env and the policy


def test_drive_vector_env_equals_sync_vector_env_of_single_envs():
    n = 4
    kw = {"randomize": True, "slope_range_deg": 5.0, "motor": "reference-gearmotor",
          "motor_spread": SPREAD}  # fmt: skip
    vec = DriveVectorEnv(n, threads=2, lanes=False, **kw)
    sync = gym.vector.SyncVectorEnv([lambda: DriveEnv(**kw) for _ in range(n)])
    _, ends = lockstep(vec, sync, seed=3, steps=300, spread=0.5)
    assert vec.observation_space.shape == (n, 7)
    assert ends >= 3
    assert vec.scenarios[0] == sync.envs[0].unwrapped.scenario


def test_policy_reads_the_command_column_only_for_tracking_controllers():
    vec = DriveVectorEnv(2)
    obs, _ = vec.reset(seed=0)
    tracking = ControllerPolicy.from_name("dscndo-drive", vec)
    plain = ControllerPolicy.from_name("dscndo", vec)
    obs = obs.copy()
    obs[:, 5:] = [[0.5, 0.0], [0.0, 0.0]]
    moved = tracking(obs)
    still = ControllerPolicy.from_name("dscndo-drive", vec)(np.delete(obs, [5, 6], axis=1))
    assert not np.array_equal(moved[0], still[0])  # the command reached the controller
    assert np.array_equal(moved[1], still[1])  # zero command = no command
    assert np.array_equal(plain(obs), ControllerPolicy.from_name("dscndo", vec)(obs[:, :5]))
    with pytest.raises(ParameterError, match="observation has shape"):
        plain(np.zeros(6))
