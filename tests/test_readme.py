"""What the README says about the test suite holds for the suite as collected."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_states_the_number_of_tests(request):
    items = request.session.items
    files = {Path(str(i.fspath)).resolve() for i in items}
    if files != {p.resolve() for p in (ROOT / "tests").rglob("test_*.py")}:
        pytest.skip("counts the whole suite: run it without selecting tests")
    said = re.search(r"`make test` runs about ([\d,]+) tests", (ROOT / "README.md").read_text())
    assert said, "README: the sentence with the number of tests is gone"
    stated = int(said.group(1).replace(",", ""))
    assert abs(len(items) - stated) <= 0.1 * len(items), (stated, len(items))
