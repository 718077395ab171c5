"""What one page of the app runs: its robots, the pushes and commands given, the settings.

A :class:`Session` belongs to one page (one WebSocket); several tabs never share one. It
holds one or two :class:`~mwip.app.live.LiveRun` robots on the same scenario, so two
controllers meet the same pushes, commands and settings. Every message of the page goes
through :meth:`Session.handle`, which checks each value as the command line checks an
argument (:mod:`mwip._validate`; a bad value raises :class:`~mwip.errors.ParameterError`
with a one-line message naming the field, the value and what is allowed) and changes the
run at the next sample.

The run is kept as a scenario file can say it: a push is a :class:`~mwip.sim.scenario.Pulse`
starting at the next sample, a drive command a step of the
:class:`~mwip.sim.profiles.CommandProfile` half a period before the next sample. Settings
that a scenario file holds for the whole run (slope, payload, noise, delay, torque limit,
gains) change the live run too, and are put on the timeline; once one of them changed
after t = 0 the run has no single scenario file, and :meth:`Session.scenario_files` says
so (Restart begins a new run at t = 0 with the settings in force).
"""

from __future__ import annotations

import importlib
import math
import tomllib
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.app.live import LiveRun
from mwip.control.catalog import ALL_CONTROLLERS, DRIVE_CONTROLLERS, controller_label
from mwip.control.gains import DSC_KEYS, TUNABLE, ControllerGains
from mwip.errors import ParameterError
from mwip.plant.cases import Case, custom_case, get_case
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import Protocol, make_controller, paper_protocol, protocol_from_dict
from mwip.sim.scenario import MAX_DELAY_PERIODS, Pulse, Scenario

__all__ = ["Session", "Robot", "robot_of", "file_exact", "gain_keys", "header", "SETTINGS",
           "controller_choices", "resolve_controller", "PUSH_DURATION", "MAX_ROBOTS",
           "SPEEDS"]  # fmt: skip

#: How long a push lasts unless the page says otherwise (s).
PUSH_DURATION = 0.1
#: Robots side by side on one page.
MAX_ROBOTS = 2
#: Playback speeds the page may choose (1 = real time).
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0)

#: The page's settings: (label, unit, lo, hi) of each; what they change is in
#: :meth:`Session._scenario_for`.
SETTINGS: dict[str, tuple[str, str, float, float]] = {
    "slope_deg": ("slope", "deg", -20.0, 20.0),
    "payload_kg": ("payload at the body's centre of mass", "kg", 0.0, 5.0),
    "tilt_noise_rad": ("tilt sensor noise (std)", "rad", 0.0, 0.05),
    "gyro_noise_rad_per_s": ("gyro noise (std)", "rad/s", 0.0, 0.5),
    "delay_s": ("actuation delay", "s", 0.0, 1.0),  # hi: Session.setting_range (20 Ts)
    "torque_limit_Nm": ("torque limit per wheel", "N m", 0.05, 10.0),
}
_PUSH_AXES = {"pitch": 1, "yaw": 2}  # the row of (1) a push acts on
_MAX_PUSH_NM = 5.0
_MAX_SPEED = 2.0  # m/s
_MAX_YAW_RATE = 6.0  # rad/s


def controller_choices(extra=()) -> tuple[str, ...]:
    """Return the controllers a page may pick: the catalogue's, then ``extra`` (module:attr)."""
    return tuple(ALL_CONTROLLERS) + tuple(e for e in extra if e not in ALL_CONTROLLERS)


def resolve_controller(name: str, case: Case, protocol: Protocol):
    """Build controller ``name`` for ``case`` under ``protocol``.

    A catalogue name is designed by :func:`mwip.sim.protocol.make_controller`;
    ``module:attr`` names a controller object or a factory ``f(params, protocol)``
    called with the case's nominal robot.
    """
    if name in ALL_CONTROLLERS:
        return make_controller(name, case, protocol)
    module, sep, attr = name.partition(":")
    if not sep or not module or not attr:
        raise ParameterError(
            f"controller = {name!r}: choose one of {', '.join(ALL_CONTROLLERS)} or give "
            "module:attr (a controller object or a factory f(params, protocol))"
        )
    try:
        target: Any = importlib.import_module(module)
        for part in attr.split("."):
            target = getattr(target, part)
    except (ImportError, AttributeError) as exc:
        raise ParameterError(f"controller = {name!r}: cannot import it ({exc})") from None
    is_object = not isinstance(target, type)
    if (
        is_object
        and callable(getattr(target, "step", None))
        and callable(getattr(target, "reset", None))
    ):
        return target
    if callable(target):
        return target(case.nominal, protocol)
    raise ParameterError(f"controller = {name!r}: neither a controller nor a factory")


def _round_trip(protocol: Protocol) -> Protocol:
    return protocol_from_dict(tomllib.loads(protocol.to_toml()), where="app")


def robot_of(protocol: Protocol) -> Case:
    """Return the protocol's ``[robot]`` case (the app's protocols always have one)."""
    if protocol.robot is None:
        raise ParameterError("the protocol has no [robot]")
    return protocol.robot


def file_exact(protocol: Protocol, case: Case) -> Protocol:
    """Return ``protocol`` on ``case`` with the numbers its scenario file reads back.

    The file writes angles in degrees; converting back may move a value by one unit in
    the last place. The live run uses the numbers of the file it will be exported to,
    so that the file replays it exactly.
    """
    p = protocol.replace(robot=case)
    for _ in range(5):
        q = _round_trip(p)
        if q.scenario(robot_of(q)) == p.scenario(robot_of(p)) and q.robot == p.robot:
            return q
        p = q
    return p


@dataclass
class Robot:
    """One robot of a page: its controller's name, its gains, its live run."""

    name: str
    gains: ControllerGains = field(default_factory=ControllerGains)
    changed: list[str] = field(default_factory=list)  # its changes after t = 0
    run: LiveRun = field(init=False, repr=False)  # set by the session

    @property
    def tracks(self) -> bool:
        """Whether the controller reads the drive command."""
        return self.name in DRIVE_CONTROLLERS or bool(
            getattr(self.run.controller, "accepts_command", False)
        )


class Session:
    """The live run of one page.

    Parameters
    ----------
    protocol : Protocol, optional
        The scenario file's protocol (default: the paper's, without its pushes).
    case : Case, optional
        The robot (default: the protocol's ``[robot]``, else ``case0``).
    controllers : sequence of str
        The first robot's controller, and the second's if two.
    extra_controllers : sequence of str
        ``module:attr`` controllers the page may pick besides the catalogue.
    """

    def __init__(self, protocol: Protocol | None = None, case: Case | None = None, *,
                 controllers=("dscndo",), extra_controllers=()) -> None:  # fmt: skip
        self.file_protocol = protocol if protocol is not None else paper_protocol().replace(
            pushes=())  # fmt: skip
        base_case = case or self.file_protocol.robot or get_case("case0")
        self.file_case = base_case
        self.choices = controller_choices(extra_controllers)
        p = self.file_protocol
        self.settings = {
            "slope_deg": math.degrees(base_case.slope),
            "payload_kg": 0.0,
            "tilt_noise_rad": p.sensors.tilt_noise,
            "gyro_noise_rad_per_s": p.sensors.gyro_noise,
            "delay_s": p.actuation_delay,
            "torque_limit_Nm": p.torque_limit,
        }
        self.speed = 1.0
        self.paused = False
        self.robots = [Robot(self._choice(n)) for n in controllers][:MAX_ROBOTS]
        if not self.robots:
            raise ParameterError("controllers: give at least one")
        self.drive_seq = 0
        self.restart()

    # --- building the run ----------------------------------------------------------
    def _choice(self, name) -> str:
        if not isinstance(name, str) or name not in self.choices:
            raise ParameterError(f"controller = {name!r}: choose one of {', '.join(self.choices)}")
        return name

    def _case(self) -> Case:
        base = self.file_case
        s = self.settings
        plant = base.plant.replace(mb=base.plant.mb + s["payload_kg"])
        return custom_case(plant, base.nominal, math.radians(s["slope_deg"]), name="custom",
                           title="User robot")  # fmt: skip

    def _protocol(self) -> Protocol:
        s = self.settings
        p = self.file_protocol
        return p.replace(
            sensors=replace(p.sensors, tilt_noise=s["tilt_noise_rad"],
                            gyro_noise=s["gyro_noise_rad_per_s"]),
            actuation_delay=s["delay_s"], torque_limit=s["torque_limit_Nm"],
            controllers=ControllerGains(),
        )  # fmt: skip

    def restart(self) -> None:
        """Begin a new run at t = 0 with the settings in force; the pushes start afresh."""
        proto = file_exact(self._protocol(), self._case())
        self.protocol = proto
        self.case = robot_of(proto)
        self.settings["slope_deg"] = math.degrees(self.case.slope)
        self.pushes: list[Pulse] = list(self.file_protocol.pushes)
        self.knots: list[tuple[float, float, float]] = []
        self.command = (0.0, 0.0)
        self.step = 0
        self.events: list[dict] = []
        self.changed: list[str] = []
        for robot in self.robots:
            robot.changed = []
            robot.run = self._new_run(robot)

    def _robot_protocol(self, robot: Robot) -> Protocol:
        return self.protocol.replace(controllers=robot.gains)

    def _new_run(self, robot: Robot) -> LiveRun:
        proto = self._robot_protocol(robot)
        controller = resolve_controller(robot.name, self.case, proto)
        return LiveRun(controller, self.scenario(), nominal=self.case.nominal,
                       label=controller_label(robot.name))  # fmt: skip

    def scenario(self) -> Scenario:
        """Return the scenario in force: the settings, the pushes and commands so far."""
        profile = None
        if self.knots:
            t, v, w = zip(*self.knots, strict=True)
            profile = CommandProfile(t, v, w)
        proto = self.protocol.replace(pushes=tuple(self.pushes), command=profile)
        return proto.scenario(self.case)

    @property
    def time(self) -> float:
        """Simulated time of the next sample (s)."""
        return self.step * self.protocol.sampling_period

    # --- the page's messages --------------------------------------------------------
    def handle(self, message) -> dict | None:
        """Apply one message of the page; return a reply for it, or None.

        Raises
        ------
        ParameterError
            For a bad value, with the one-line message shown in the page.
        """
        if not isinstance(message, dict) or not isinstance(message.get("type"), str):
            raise ParameterError("message: must be a JSON object with a 'type'")
        kind = message["type"]
        handler = getattr(self, f"on_{kind}", None) if kind.isidentifier() else None
        if handler is None or kind in ("export",):
            raise ParameterError(f"message type = {kind!r}: unknown")
        return handler(message)

    @staticmethod
    def _real(msg: dict, key: str, **rule) -> float:
        if key not in msg:
            raise ParameterError(f"app.{key}: missing")
        return real_number("app", key, msg[key], **rule)

    def on_push(self, msg: dict) -> None:
        """Push the robots: ``axis`` pitch or yaw, ``size`` (N m), ``duration`` (s)."""
        axis = msg.get("axis")
        if axis not in _PUSH_AXES:
            raise ParameterError(f"app.axis = {axis!r}: choose 'pitch' or 'yaw'")
        size = self._real(msg, "size_Nm", lo=-_MAX_PUSH_NM, hi=_MAX_PUSH_NM, unit="N m")
        duration = PUSH_DURATION
        if "duration_s" in msg:
            duration = self._real(msg, "duration_s", lo=0.005, hi=2.0, unit="s")
        torque = [0.0, 0.0, 0.0]
        torque[_PUSH_AXES[axis]] = size
        start = self.time
        self.pushes.append(Pulse(start, start + duration, (torque[0], torque[1], torque[2])))
        self._event(f"{axis} push {size:+g} N m for {duration:g} s", "push")
        self._apply()

    def on_drive(self, msg: dict) -> dict:
        """Set the drive command: ``speed_m_per_s``, ``yaw_rate_rad_per_s``; ``seq`` echoed."""
        v = self._real(msg, "speed_m_per_s", lo=-_MAX_SPEED, hi=_MAX_SPEED, unit="m/s")
        w = self._real(msg, "yaw_rate_rad_per_s", lo=-_MAX_YAW_RATE, hi=_MAX_YAW_RATE,
                       unit="rad/s")  # fmt: skip
        seq = whole_number("app", "seq", msg.get("seq", 0), minimum=0)
        self.drive_seq = max(self.drive_seq, seq)
        if (v, w) == self.command:
            return {"type": "ack", "seq": seq}
        Ts = self.protocol.sampling_period
        # A step half a period before the next sample: no sampling instant sits on it.
        t = 0.0 if self.step == 0 else (self.step - 0.5) * Ts
        old = self.command
        if self.knots and self.knots[-1][0] == t:
            self.knots[-1] = (t, v, w)
        elif t == 0.0:
            self.knots.append((0.0, v, w))
        else:
            if not self.knots:
                self.knots.append((0.0, 0.0, 0.0))
            self.knots += [(t, old[0], old[1]), (t, v, w)]
        self.command = (v, w)
        self._apply()
        return {"type": "ack", "seq": seq}

    def setting_range(self, name: str) -> tuple[float, float]:
        """Return the range (lo, hi) of setting ``name`` of :data:`SETTINGS` on this page.

        The table's, except the actuation delay, which the loop carries up to
        :data:`~mwip.sim.scenario.MAX_DELAY_PERIODS` sampling periods of the protocol.

        Parameters
        ----------
        name : str
            A key of :data:`SETTINGS`.

        Returns
        -------
        tuple of float
            The lowest and highest value, in the setting's unit.
        """
        _, _, lo, hi = SETTINGS[name]
        if name == "delay_s":
            hi = MAX_DELAY_PERIODS * self.protocol.sampling_period
        return lo, hi

    def on_set(self, msg: dict) -> None:
        """Change a setting of :data:`SETTINGS`: ``name``, ``value`` (its unit)."""
        name = msg.get("name")
        if name not in SETTINGS:
            raise ParameterError(f"app.name = {name!r}: choose one of {', '.join(SETTINGS)}")
        label, unit, _, _ = SETTINGS[name]
        lo, hi = self.setting_range(name)
        if "value" not in msg:
            raise ParameterError(f"app.{name}: no value given")
        value = real_number("app", name, msg["value"], lo=lo, hi=hi, unit=unit)
        old = dict(self.settings)
        self.settings[name] = value
        try:
            if self.step == 0:
                self.restart()  # nothing run yet: the run starts with it
            else:
                self._rebuild()
        except ParameterError:
            self.settings = old
            raise
        if self.step > 0:
            text = f"{label} {old[name]:g} -> {value:g} {unit}"
            self.changed.append(f"the {label} changed at t = {self.time:.3f} s")
            self._event(text, "setting")

    def _rebuild(self) -> None:
        """Put the settings in force on the live runs (at their next sample)."""
        case = self._case()
        proto = self._protocol()
        self.case, self.protocol = case, proto.replace(robot=case)
        scenario = self.scenario()
        for robot in self.robots:
            controller = resolve_controller(robot.name, case, self._robot_protocol(robot))
            robot.run.set_scenario(scenario)
            robot.run.set_controller(controller)

    def on_gain(self, msg: dict) -> None:
        """Set a gain of robot ``robot`` (0 or 1): ``key`` (scenario-file key), ``value``."""
        index = whole_number("app", "robot", msg.get("robot", 0), minimum=0,
                             maximum=len(self.robots) - 1)  # fmt: skip
        robot = self.robots[index]
        if robot.name not in TUNABLE:
            raise ParameterError(
                f"app.gain: {robot.name} has no settable gains; choose a controller of "
                f"{', '.join(TUNABLE)}"
            )
        key = msg.get("key")
        keys = gain_keys(robot.name)
        if key not in keys:
            raise ParameterError(f"app.key = {key!r}: choose one of {', '.join(keys)}")
        value = msg.get("value")
        if key in ("Q", "R"):
            n = 4 if key == "Q" else 2
            if not isinstance(value, list) or len(value) != n:
                raise ParameterError(f"app.{key} = {value!r}: must be {n} diagonal entries")
            value = [real_number("app", f"{key}[{i}]", v, lo=0.0, lo_open=key == "R")
                     for i, v in enumerate(value)]  # fmt: skip
        else:
            value = real_number("app", key, value, lo=0.0, lo_open=True)
        gains = robot.gains.with_values(robot.name, {key: value})
        controller = resolve_controller(robot.name, self.case,
                                        self.protocol.replace(controllers=gains))  # fmt: skip
        robot.gains = gains
        if self.step == 0:
            robot.run = self._new_run(robot)
            return
        robot.run.set_controller(controller)
        robot.changed.append(f"a gain of {robot.name} changed at t = {self.time:.3f} s")
        self._event(f"{robot.name}: {key} = {value}", "gain", robot=index)

    def on_controllers(self, msg: dict) -> None:
        """Choose the robots' controllers (``names``: one or two); the run restarts."""
        names = msg.get("names")
        if not isinstance(names, list) or not 1 <= len(names) <= MAX_ROBOTS:
            raise ParameterError(f"app.names = {names!r}: give 1 or {MAX_ROBOTS} controllers")
        new = [Robot(self._choice(n)) for n in names]
        old = self.robots
        self.robots = new
        try:
            self.restart()
        except ParameterError:
            self.robots = old
            self.restart()
            raise

    def on_clock(self, msg: dict) -> None:
        """Set the playback: ``speed`` (one of :data:`SPEEDS`), ``paused`` (bool)."""
        if "speed" in msg:
            speed = self._real(msg, "speed", lo=min(SPEEDS), hi=max(SPEEDS))
            if speed not in SPEEDS:
                raise ParameterError(
                    f"app.speed = {speed!r}: choose one of {', '.join(map(str, SPEEDS))}"
                )
            self.speed = speed
        if "paused" in msg:
            if not isinstance(msg["paused"], bool):
                raise ParameterError(f"app.paused = {msg['paused']!r}: must be true or false")
            self.paused = msg["paused"]

    def on_restart(self, msg: dict) -> None:
        """Begin a new run at t = 0 with the settings in force."""
        self.restart()

    def _apply(self) -> None:
        scenario = self.scenario()
        for robot in self.robots:
            robot.run.set_scenario(scenario)

    def _event(self, text: str, kind: str, robot: int | None = None) -> None:
        self.events.append({"t": self.time, "text": text, "kind": kind, "robot": robot})

    # --- running --------------------------------------------------------------------
    def advance(self, n_steps: int, pool=None) -> list[dict]:
        """Run every robot over the next ``n_steps`` samples; return their windows.

        ``pool`` (a ``concurrent.futures`` executor) runs the robots in parallel: the
        compiled loop releases the GIL.
        """
        runs = [r.run for r in self.robots]
        if pool is not None and len(runs) > 1:
            windows = list(pool.map(lambda r: r.advance(n_steps), runs))
        else:
            windows = [r.advance(n_steps) for r in runs]
        if any(r.running for r in runs) or n_steps == 0:
            self.step += int(max((w["t"].size for w in windows), default=0))
        return windows

    # --- keeping it -----------------------------------------------------------------
    def replay_blockers(self, robot: Robot) -> list[str]:
        """Return why ``robot``'s run has no single scenario file (empty: it has one)."""
        return self.changed + robot.changed

    def scenario_files(self) -> list[tuple[Robot, str]]:
        """Return each robot's run as a scenario file that replays it exactly.

        Checked: the file, read back, gives the live run's scenario and the controller's
        configuration, number for number.

        Raises
        ------
        ParameterError
            When a setting changed after t = 0 (the file holds one value per run), or
            nothing has run yet.
        """
        if self.step == 0:
            raise ParameterError("export: nothing has run yet")
        out = []
        for robot in self.robots:
            blockers = self.replay_blockers(robot)
            if blockers:
                raise ParameterError(
                    f"export: {blockers[0]}; a scenario file holds one value for the whole "
                    "run: press Restart to begin a run with the settings in force"
                )
            run = robot.run
            profile = run.scenario.command
            proto = self._robot_protocol(robot).replace(
                pushes=tuple(self.pushes), command=profile, duration=run.time
            )
            text = header(robot, run) + proto.to_toml()
            back = protocol_from_dict(tomllib.loads(text), where="export")
            live = run.scenario.replace(duration=run.time)
            if back.scenario(robot_of(back)) != live:
                raise ParameterError("export: the scenario file does not read back as this run")
            if robot.name in ALL_CONTROLLERS:
                again = make_controller(robot.name, robot_of(back), back)
                inner = getattr(again, "controller", again)
                if not np.array_equal(inner.config, run.config):
                    raise ParameterError("export: the file's controller is not the live one")
            out.append((robot, text))
        return out


def gain_keys(name: str) -> tuple[str, ...]:
    """Return the scenario-file gain keys the page may set for controller ``name``."""
    if name in ("dsc", "dscndo"):
        return (*DSC_KEYS, "x_inv")
    if name == "lqr":
        return ("Q", "R")
    return ()


def header(robot: Robot, run: LiveRun) -> str:
    """Return the comment lines that open an exported scenario file."""
    replay = (
        f"mwip simulate --case custom --controller {robot.name} --scenario FILE"
        if robot.name in ALL_CONTROLLERS
        else "mwip.simulate(controller, load_protocol(FILE).scenario(load_protocol(FILE).robot))"
    )
    return (
        f"# A run of mwip app: {controller_label(robot.name)}, {run.time:g} s, "
        f"{run.scenario.name}; {run.label}: {'running' if run.running else 'ended'}.\n"
        f"# Replay: {replay}\n"
    )
