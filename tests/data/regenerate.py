"""Regenerate the stored reference numbers of the reproduction study.

Run only when a change is meant to move the numbers, and say so in the commit; then
regenerate the README figures too (mwip reproduce --out docs/figures --force):
    .venv/bin/python tests/data/regenerate.py
"""

from pathlib import Path

from mwip.sim.protocol import paper_protocol
from mwip.studies.reproduce import run_study

HERE = Path(__file__).parent

if __name__ == "__main__":
    protocol = paper_protocol()
    table, _ = run_study(protocol)
    (HERE / "table4_reference.csv").write_text(table.to_csv())
    lagfree = protocol.replace(
        sensors=protocol.sensors.__class__(
            protocol.sensors.tilt_noise, protocol.sensors.gyro_noise, 0
        )
    )
    variant, _ = run_study(lagfree)
    (HERE / "table4_lagfree_reference.csv").write_text(variant.to_csv())
