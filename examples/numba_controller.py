"""Your own controller at built-in speed: an @njit step (mwip.control.numba_controller).

A state feedback ``u = K y`` written as a numba step function, with the gain of an LQR
designed on the nominal robot (put your own law in ``my_step``). It runs in the
simulator's compiled loop and in the Monte Carlo batch kernel.

Run: ``python examples/numba_controller.py``
"""

from __future__ import annotations

from numba import njit

import mwip
from mwip.control import LQR
from mwip.control.numba_controller import NumbaController
from mwip.studies import montecarlo


@njit(cache=True)
def my_step(params, mem, y, mem_next):
    # params: your float64 array; mem: your memory (read only); y = [theta, theta_dot,
    # psi_dot, alpha, alpha_dot] (rad, rad/s). Write the next memory, return (u_r, u_l).
    ur = 0.0
    ul = 0.0
    for i in range(5):
        ur += params[i] * y[i]
        ul += params[5 + i] * y[i]
    mem_next[0] = mem[0] + 1.0  # e.g. a sample counter
    return ur, ul


def main() -> None:
    case = mwip.get_case("case0")
    K = LQR.design(case.nominal).K  # (2, 5) on y
    ctrl = NumbaController(my_step, K.ravel(), memory_size=1, name="my-numba")
    result = mwip.simulate(ctrl, mwip.paper_protocol().scenario(case))
    print(f"{ctrl.name}: {result.message}")
    table = montecarlo.run(montecarlo.MonteCarloSpec(n=20, controllers=("dscndo", ctrl), seed=0))
    print(montecarlo.summary_table_markdown(montecarlo.summarize(table)))


if __name__ == "__main__":
    main()
