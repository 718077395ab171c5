"""Balance the robot on a slope with DSC and DSCNDO, and look at what the observer sees.

python examples/quickstart.py [OUT.png]
"""

import math
import sys

import mwip
from mwip.control import DSC, DSCNDO

case = mwip.CASES["case2"]  # the reference robot on a 5 degree slope, facing uphill
protocol = mwip.paper_protocol()  # 10 s, Ts = 5 ms, sensor noise, two pushes
scenario = protocol.scenario(case)

for controller in (DSC(case.nominal), DSCNDO(case.nominal)):
    result = mwip.simulate(controller, scenario)
    m = mwip.run_metrics(result)
    print(
        f"{controller.name:>7}: {result.message}; RMS tilt {math.degrees(m.rms_tilt):.3f} deg, "
        f"RMS yaw {math.degrees(m.rms_yaw):.3f} deg, rolled {m.distance:.2f} m"
    )

# What the observer sees: on Case 1 (heavier, taller load than the model assumes) its
# estimate follows the lumped disturbance tau_d of (5)-(7), model error plus friction.
heavy = mwip.CASES["case1"]
# Ideal sensors: with noise, q'' (and so tau_d) jitters far faster than the observer tracks.
result = mwip.simulate(
    DSCNDO(heavy.nominal), protocol.scenario(heavy), sensors=mwip.SensorModel.ideal()
)
i = 500  # t = 2.5 s, between the start and the first push
true = mwip.model.lumped_disturbance(heavy.nominal, heavy.plant, result.state[i], result.torque[i])
est = [result.signals[f"tau_hat_{j}"][i] for j in (1, 2, 3)]
print("tau_d at t = 2.5 s, true:     ", " ".join(f"{v:+.5f}" for v in true), "N m")
print("tau_d at t = 2.5 s, estimated:", " ".join(f"{v:+.5f}" for v in est), "N m")

if len(sys.argv) > 1:
    from mwip.plots import plot_result

    print("wrote", plot_result(result, sys.argv[1]))
