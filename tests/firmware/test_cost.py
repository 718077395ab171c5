"""The cost of a step on the chips (mwip.firmware.cost) for classic controllers in the loop."""

import pytest

from mwip.firmware.cost import chip_costs, cost_table

needs_m3 = pytest.mark.needs_target("cortex-m3")
needs_avr = pytest.mark.needs_target("atmega328p")


@needs_m3
@needs_avr
def test_chip_costs_of_a_classic_controller_on_both_chips():
    rows = chip_costs(["pid"], duration=0.1)  # 20 steps of the paper protocol
    assert [(r.controller, r.target, r.unit) for r in rows] == [
        ("pid", "cortex-m3", "instructions"), ("pid", "atmega328p", "cycles")]  # fmt: skip
    m3, avr = rows
    for r in rows:
        assert r.steps == 20 and r.outcome.startswith("completed")
        assert 0 < r.mean <= r.max and 1 <= r.max_step < r.steps
        assert r.agreement.same_outcome
    # the PID's step has no libm call: soft-float double on the Cortex-M3 rounds as the
    # host's SSE does, so the chip's torques are the numba step's bit for bit
    assert m3.precision == "double" and m3.agreement.torque_abs == 0.0
    assert avr.precision == "float" and avr.agreement.torque_rel < 1e-3
    # a few hundred instructions / a few thousand cycles: far below a 5 ms period
    assert m3.max_percent < 10.0 and avr.max_percent < 20.0
    table = cost_table(rows)
    assert table.count("\n") == 2 and f"{m3.max:,}" in table and f"{avr.max:,}" in table


def test_benchmark_chips_without_the_toolchains_is_one_line_and_writes_nothing(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PATH": str(tmp_path / "no-tools")}  # no compiler, no emulator
    p = subprocess.run([sys.executable, "-m", "mwip", "benchmark", "--small", "--chips",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True,
                       env=env, timeout=300, check=False)  # fmt: skip
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "target cortex-m3" in lines[0]
    assert "arm-none-eabi-gcc" in lines[0] and "install the toolchains with" in lines[0]
    assert not (tmp_path / "out").exists()


@needs_avr
def test_the_mpc_fits_the_atmega328p_and_solves_its_qp_there():
    # the first 0.2 s of the protocol start tilted: the QP's box is active
    (row,) = chip_costs(["mpc"], targets=("atmega328p",), duration=0.2)
    assert row.ram_bytes < 2048  # 2 KB: static (the QP's H, KU, F) + peak stack
    assert row.agreement.torque_rel < 1e-3 and row.agreement.same_outcome
    assert row.max > 80_000  # a constrained solve costs more than a 5 ms period
