"""``mwip app``'s bad options: one line, exit status 2, before any server starts."""

import pytest

from _cli_helpers import run


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "70000"], "--port = 70000"),
        (["--controller", "nope"], "--controller nope: choose one of"),
        (["--controller", "lqr", "--controller", "dsc", "--controller", "lqi"], "at most 2"),
    ],
)
def test_a_bad_option_is_one_line_and_status_2(tmp_path, args, message):
    pytest.importorskip("starlette", reason='needs the extra app: pip install -e ".[app]"')
    proc = run("app", "--no-browser", *args, cwd=tmp_path)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []  # no export folder made
