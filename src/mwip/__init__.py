"""mwip: the mobile wheeled inverted pendulum of Huang et al. (IEEE TCST 2015).

The public API: parameters and cases, the model, the sampled-data simulator, the
controllers (in :mod:`mwip.control`), metrics and the reproduction study; the robot as
built in :mod:`mwip.plant.motor`, :mod:`mwip.plant.sensors`, :mod:`mwip.plant.estimators` and
:mod:`mwip.plant.robots`. Plotting lives
in :mod:`mwip.viz.figures` and imports matplotlib only when used.
"""

from mwip import _numba_cache  # noqa: F401, I001  (keys the kernel cache; before any kernel)
from mwip._version import VERSION
from mwip._gym import register_when_gymnasium_loads
from mwip import control, errors
from mwip import mujoco  # noqa: F401  (registers simulate(..., plant="mujoco"))
from mwip.plant import estimators, model, motor, robots, sensors
from mwip.plant.cases import CASES, Case, custom_case, get_case
from mwip.sim.metrics import RunMetrics, run_metrics
from mwip.plant.params import REFERENCE_LOAD, BodyPart, RobotParams, body_from_parts
from mwip.sim.protocol import Protocol, load_protocol, paper_protocol
from mwip.sim.loop import simulate
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import Pulse, Scenario, SensorModel

__all__ = [
    "RobotParams", "BodyPart", "body_from_parts", "REFERENCE_LOAD",
    "Case", "CASES", "get_case", "custom_case",
    "Scenario", "SensorModel", "Pulse", "SimulationResult", "simulate",
    "Protocol", "load_protocol", "paper_protocol",
    "RunMetrics", "run_metrics",
    "control", "errors", "model", "motor", "sensors", "estimators", "robots",
]  # fmt: skip
__version__ = VERSION

# gymnasium.make("mwip:mwip/Balance-v0") and "mwip:mwip/Drive-v0" (docs/envs).
register_when_gymnasium_loads()
