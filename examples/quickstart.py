"""Balance the robot on a slope with DSC and DSCNDO, and look at what the observer sees.

python examples/quickstart.py [OUT.png]

With OUT.png it also draws what it prints: the tilt of DSC and DSCNDO on the slope, and
the observer's estimate against the true lumped disturbance on Case 1.
"""

import math
import sys

import numpy as np

import mwip
from mwip.control import DSC, DSCNDO

case = mwip.CASES["case2"]  # the reference robot on a 5 degree slope, facing uphill
protocol = mwip.paper_protocol()  # 10 s, Ts = 5 ms, sensor noise, two pushes
scenario = protocol.scenario(case)

on_slope = {}
for controller in (DSC(case.nominal), DSCNDO(case.nominal)):
    result = mwip.simulate(controller, scenario)
    on_slope[controller.name] = result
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
true = mwip.plant.model.lumped_disturbance(
    heavy.nominal, heavy.plant, result.state[i], result.torque[i]
)
est = [result.signals[f"tau_hat_{j}"][i] for j in (1, 2, 3)]
print("tau_d at t = 2.5 s, true:     ", " ".join(f"{v:+.5f}" for v in true), "N m")
print("tau_d at t = 2.5 s, estimated:", " ".join(f"{v:+.5f}" for v in est), "N m")

if len(sys.argv) > 1:
    from matplotlib.figure import Figure

    # The true tau_d at every sample (the pushes are part of it: tau_ext).
    t = result.time[:-1]
    pushes = sum(pulse.sample(t) for pulse in result.scenario.disturbance)
    tau_d = np.array(
        [
            mwip.plant.model.lumped_disturbance(
                heavy.nominal, heavy.plant, result.state[k], result.torque[k], tau_ext=pushes[k]
            )
            for k in range(result.torque.shape[0])
        ]
    )
    fig = Figure(figsize=(10, 7.5), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    for (name, res), color in zip(on_slope.items(), ("#ff7f0e", "#2ca02c"), strict=True):
        rms = math.degrees(mwip.run_metrics(res).rms_tilt)
        axes[0].plot(res.time, np.degrees(res.theta), color=color, lw=1.0,
                     label=f"{name.upper()} (RMS {rms:.3f} deg)")  # fmt: skip
    axes[0].set_ylabel("tilt theta (deg)")
    axes[0].set_title(f"{case.title}: DSC vs DSCNDO (sensor noise, pushes)", loc="left",
                      fontsize=10)  # fmt: skip
    axes[0].legend(fontsize=8, loc="upper right")
    rows = ("psi row (wheels)", "theta row (tilt)", "alpha row (yaw)")
    for j, ax in enumerate(axes[1:]):
        ax.plot(t, tau_d[:, j], color="k", lw=1.6, label="true tau_d (plant vs model)")
        ax.plot(t, result.signals[f"tau_hat_{j + 1}"], color="#2ca02c", lw=1.0, ls="--",
                label="NDO estimate")  # fmt: skip
        ax.set_ylabel(f"{rows[j]}\n(N m)", fontsize=9)
        ax.axvline(t[i], color="0.5", lw=0.6, ls=":")
        ax.grid(alpha=0.3)
    axes[0].grid(alpha=0.3)
    axes[1].set_title(
        f"{heavy.title}, DSCNDO, ideal sensors: lumped disturbance tau_d and its estimate "
        "(dotted: t = 2.5 s, printed)",
        loc="left", fontsize=10,
    )  # fmt: skip
    axes[1].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.savefig(sys.argv[1], dpi=100)
    print("wrote", sys.argv[1])
