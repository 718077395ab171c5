"""Write your own controller in Python and run it in the same sampled-data loop.

A controller is any object with reset(y0) -> memory and step(memory, y) ->
(torque, memory); applied(memory, torque) -> memory is told the torque after the
actuator limit. Here: the paper's LQR gains plus a yaw-angle term and a first-order
low-pass on the wheel speed, kept as explicit memory.

    python examples/custom_controller.py
"""

import math

import numpy as np

import mwip
from mwip.control import PAPER_LQR_GAIN


class FilteredLQR:
    name = "lqr+filter"

    def __init__(self, K, *, yaw_gain=0.3, cutoff_hz=15.0, sampling_period=0.005):
        self.K = np.asarray(K)  # on [theta, psi_dot, theta_dot, alpha_dot]
        self.yaw_gain = yaw_gain
        self.a = math.exp(-2 * math.pi * cutoff_hz * sampling_period)
        self.sampling_period = sampling_period

    def reset(self, y0):
        return np.array([y0[2]])  # filtered wheel speed

    def step(self, memory, y):
        theta, theta_dot, psi_dot, alpha, alpha_dot = y
        speed = self.a * memory[0] + (1 - self.a) * psi_dot
        u = self.K @ np.array([theta, speed, theta_dot, alpha_dot])
        u += np.array([-1.0, 1.0]) * self.yaw_gain * alpha
        return u, np.array([speed])


case = mwip.CASES["case0"]
scenario = mwip.paper_protocol().scenario(case)
for controller in (mwip.control.LQR.paper(), FilteredLQR(PAPER_LQR_GAIN)):
    result = mwip.simulate(controller, scenario)
    m = mwip.run_metrics(result)
    print(
        f"{controller.name:>10}: {result.status}; RMS tilt {math.degrees(m.rms_tilt):.3f} deg, "
        f"at torque limit {100 * m.saturation:.0f}% of samples"
    )
