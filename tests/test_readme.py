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


def _tables(text: str) -> list[list[str]]:
    """The Markdown tables of ``text``, each as its lines (header, rule, rows)."""
    tables, current = [], []
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            current.append(line.strip())
        elif current:
            tables.append(current)
            current = []
    return [t for t in tables if len(t) > 2 and set(t[1]) <= set("|-: ")]


def _pages() -> list[Path]:
    pages = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
    return [p for p in pages if "figures" not in p.parts and "_build" not in p.parts]


def _result_tables() -> list[list[str]]:
    files = sorted((ROOT / "docs" / "figures").glob("*.md")) + sorted(
        (ROOT / "results").rglob("*.md")
    )
    return [t for f in files for t in _tables(f.read_text())]


def test_every_table_copied_from_a_results_file_equals_that_file():
    sources = _result_tables()
    headers = {t[0] for t in sources}
    copied = 0
    for page in _pages():
        for table in _tables(page.read_text()):
            if table[0] in headers:
                assert table in sources, f"{page.name}: table '{table[0][:60]}...' differs"
                copied += 1
    assert copied >= 3  # Table IV, its lag-free variant, the Monte Carlo summary


def test_the_stated_number_of_runs_of_the_reproduction_is_the_studys():
    from mwip.control.catalog import CONTROLLERS, PAPER_CONTROLLERS
    from mwip.plant.cases import CASES

    table4 = len(CASES) * len(CONTROLLERS)
    asbuilt = len(CASES) * len(PAPER_CONTROLLERS)
    text = (ROOT / "docs" / "paper" / "reproduction.md").read_text()
    said = re.search(r"`mwip reproduce` makes (\d+) runs: (\d+) for\s+Table IV and its "
                     r"lag-free variant below, (\d+) for the robot as built", text)  # fmt: skip
    assert said, "docs/paper/reproduction.md: the sentence with the number of runs is gone"
    assert tuple(map(int, said.groups())) == (2 * table4 + asbuilt, 2 * table4, asbuilt)
    for page in _pages():
        for n in re.findall(r"[Tt]he (\d+) runs", page.read_text()):
            assert int(n) in (2 * table4 + asbuilt, 2 * table4, table4, asbuilt), page.name


def test_the_readme_is_short():
    assert len((ROOT / "README.md").read_text().splitlines()) <= 200
