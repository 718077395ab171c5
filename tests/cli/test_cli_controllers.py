"""Controllers named on the command line: a built-in name or MODULE:ATTR on every command
that takes one (mwip.cli._common.controller_entry, through mwip.studies.entries), their
help, and the bad values a user meets: exit status 2, one line naming the argument and the
value, no traceback, every file as it was."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from _cli_helpers import MWIP, run, snapshot
from mwip.control.catalog import ALL_CONTROLLERS

# A user's module beside their scenario: a compiled object, a factory, a Python class, and
# things that are not controllers.
USER_MODULE = '''\
import numpy as np
from mwip.control import LQR

paper = LQR.paper(sampling_period=0.005, torque_limit=1.5)
not_a_controller = 42


def designed(params, protocol):
    """The catalogue's "lqr", designed by the user."""
    return LQR.design(params, discrete=True, sampling_period=protocol.sampling_period,
                      torque_limit=protocol.torque_limit)


def broken(params, protocol):
    raise RuntimeError("my design diverged")


def returns_a_number(params, protocol):
    return 3.0


class PD:
    """A Python state feedback on y = [theta, theta', psi', alpha, alpha']."""

    name = "pd"

    def __init__(self, params, protocol):
        self.sampling_period = protocol.sampling_period
        self.K = np.array([[3.0, 0.3, 0.0, 0.0, 0.05], [3.0, 0.3, 0.0, 0.0, 0.05]])

    def reset(self, y0):
        return np.zeros(0)

    def step(self, memory, y):
        return self.K @ np.asarray(y), memory
'''


@pytest.fixture
def work(tmp_path):
    (tmp_path / "userctrl.py").write_text(USER_MODULE, encoding="utf-8")
    return tmp_path


def _metrics(stdout: str) -> list[str]:
    """The metric lines of ``mwip simulate`` (every line after the first)."""
    return stdout.splitlines()[1:]


SIM = ("simulate", "--case", "case0", "--duration", "1", "--controller")


def test_an_object_a_factory_and_a_class_run_as_the_built_ins_do(work):
    paper = run(*SIM, "userctrl:paper", cwd=work)
    assert paper.returncode == 0, paper.stderr
    builtin = run(*SIM, "lqr-paper", cwd=work)
    assert _metrics(paper.stdout) == _metrics(builtin.stdout)
    designed = run(*SIM, "userctrl:designed", cwd=work)
    assert designed.returncode == 0, designed.stderr
    assert _metrics(designed.stdout) == _metrics(run(*SIM, "lqr", cwd=work).stdout)
    pd = run(*SIM, "userctrl:PD", cwd=work)
    assert pd.returncode == 0, pd.stderr
    assert pd.stdout.startswith("pd on case0: completed 1 s")


def test_the_console_script_imports_from_the_current_folder(work):
    mwip = shutil.which("mwip", path=str(Path(sys.executable).parent))
    if mwip is None:
        pytest.skip("no mwip console script beside the interpreter")
    done = subprocess.run([mwip, *SIM, "userctrl:paper"], capture_output=True, text=True,
                          cwd=work, timeout=300, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("lqr-paper on case0")


def test_montecarlo_runs_a_module_attr_beside_a_built_in(work):
    done = run("montecarlo", "--n", "2", "--controllers", "lqr-paper,userctrl:paper",
               "--out", "mc", "--no-figure", cwd=work)  # fmt: skip
    assert done.returncode == 0, done.stderr
    from mwip.studies.montecarlo import read_table

    table = read_table(next((work / "mc").glob("runs.*")))
    builtin, mine = (table.for_controller(c).columns for c in ("lqr-paper", "userctrl:paper"))
    assert len(builtin["run"]) == len(mine["run"]) == 2
    for column in ("status", "rms_tilt_rad", "rms_torque_Nm", "distance_m"):
        assert list(builtin[column]) == list(mine[column]), column


def test_export_c_writes_a_compiled_module_attr_as_its_built_in(work):
    (work / "a").mkdir()
    (work / "b").mkdir()
    mine = run("export-c", "--controller", "userctrl:paper", "--out", "a", cwd=work)
    assert mine.returncode == 0, mine.stderr
    builtin = run("export-c", "--controller", "lqr-paper", "--out", "b", cwd=work)
    assert builtin.returncode == 0, builtin.stderr
    for f in ("mwip_ctrl.h", "mwip_ctrl.c"):
        assert (work / "a" / f).read_bytes() == (work / "b" / f).read_bytes()


NOT_EXPORTABLE = "is a PD, a Python controller"
# (id, arguments, words the one line must hold)
BAD = [
    ("sim-unknown", (*SIM, "nope"), "--controller nope: unknown controller 'nope'; choose from: "
     f"{', '.join(ALL_CONTROLLERS)}, or give MODULE:ATTR"),
    ("sim-no-module", (*SIM, "nomod:x"), "--controller nomod:x: cannot import module 'nomod' "
     "(ModuleNotFoundError"),
    ("sim-no-attr", (*SIM, "userctrl:nope"),
     "--controller userctrl:nope: module 'userctrl' has no attribute 'nope'"),
    ("sim-not-a-controller", (*SIM, "userctrl:not_a_controller"),
     "--controller userctrl:not_a_controller: not_a_controller is of type int, not a "
     "controller object, a factory(params, protocol) or a class"),
    ("sim-malformed", (*SIM, "userctrl:"), "--controller userctrl:: write a reference as "
     "MODULE:ATTR"),
    ("sim-factory-raises", (*SIM, "userctrl:broken"), "--controller userctrl:broken: calling "
     "it with (params, protocol) raised RuntimeError: my design diverged"),
    ("sim-factory-returns-a-number", (*SIM, "userctrl:returns_a_number"),
     "--controller userctrl:returns_a_number: its factory returned 3.0"),
    ("mc-no-attr", ("montecarlo", "--n", "2", "--controllers", "dscndo,userctrl:nope", "--out",
                    "mc"), "--controllers dscndo,userctrl:nope: controller 'userctrl:nope': module "
     "'userctrl' has no attribute 'nope'"),
    ("mc-unknown", ("montecarlo", "--n", "2", "--controllers", "dscndo,nope", "--out", "mc"),
     "--controllers dscndo,nope: unknown controller 'nope'"),
    ("tune-python", ("tune", "--controller", "userctrl:PD", "--out", "t"),
     "--controller userctrl:PD: a controller of your own, whose gains mwip cannot set"),
    ("tune-lqr-paper", ("tune", "--controller", "lqr-paper", "--out", "t"),
     "--controller lqr-paper: a built-in without settable gains; tune searches the gains of "
     "dsc, dscndo, lqr, pid, poleplace, lqg, smc, adrc, mpc, backstepping"),
    ("tune-unknown", ("tune", "--controller", "nope", "--out", "t"),
     "--controller nope: unknown controller 'nope'"),
    ("tune-limits", ("tune", "--controller", "pid", "--design-limits", "--out", "t"),
     "design_limits (--design-limits): checks Theorem 1 and the rate limits of DSC/DSCNDO's "
     "gains; pid has none of them"),
    ("tune-no-module", ("tune", "--controller", "nomod:x", "--out", "t"),
     "--controller nomod:x: cannot import module 'nomod'"),
    ("export-python", ("export-c", "--controller", "userctrl:PD", "--out", "fw"),
     f"--controller userctrl:PD: {NOT_EXPORTABLE}; export-c writes C from compiled ones only"),
    ("export-no-attr", ("export-c", "--controller", "userctrl:nope", "--out", "fw"),
     "--controller userctrl:nope: module 'userctrl' has no attribute 'nope'"),
    ("firmware-python", ("firmware", "build", "--target", "cortex-m3", "--controller",
                         "userctrl:PD", "--out", "fw"), f"--controller userctrl:PD: "
     f"{NOT_EXPORTABLE}; the firmware is built from compiled ones only"),
    ("pil-no-module", ("firmware", "pil", "--target", "cortex-m3", "--controller", "nomod:x"),
     "--controller nomod:x: cannot import module 'nomod'"),
]  # fmt: skip


@pytest.mark.parametrize(("args", "words"), [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_a_bad_controller_is_one_line_exit_2_and_changes_nothing(work, args, words):
    before = snapshot(work)
    done = run(*args, cwd=work)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"mwip {args[0]}: error: "), lines[0]
    assert words in lines[0], lines[0]
    # Nothing written, nothing changed; importing the user's module may cache its bytecode.
    after = {k: v for k, v in snapshot(work).items() if not k.startswith("__pycache__")}
    assert after == before


def test_a_module_attr_for_another_sampling_period_is_named(work):
    (work / "slow.toml").write_text("[protocol]\nsampling_period = 0.01\nsubstep = 0.002\n")
    before = snapshot(work)
    for command in (SIM, ("export-c", "--out", "fw", "--controller")):
        done = run(*command, "userctrl:paper", "--scenario", "slow.toml", cwd=work)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr
        assert lines[0] == (
            f"mwip {command[0]}: error: --controller userctrl:paper: built for a sampling "
            "period of 0.005 s, but the protocol (--scenario, or the paper's) samples every "
            "0.01 s; build it for protocol.sampling_period (a factory or a class is given the "
            "protocol)"
        )
    # A factory is given the protocol: it makes the controller for the scenario's period.
    done = run(*SIM, "userctrl:designed", "--scenario", "slow.toml", cwd=work)
    assert done.returncode == 0, done.stderr
    after = {k: v for k, v in snapshot(work).items() if not k.startswith("__pycache__")}
    assert after == before


HELP = [("simulate",), ("montecarlo",), ("export-c",), ("firmware", "build"),
        ("firmware", "pil")]  # fmt: skip


@pytest.mark.parametrize("command", HELP, ids=" ".join)
def test_help_lists_every_built_in_and_module_attr(command):
    from mwip.control.catalog import ALL_CONTROLLERS

    wide = dict(os.environ, COLUMNS="1000")  # no line breaks inside a name (dscndo-drive)
    done = subprocess.run([*MWIP, *command, "--help"], capture_output=True, text=True,
                          env=wide, timeout=120, check=False)  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())
    assert f"({', '.join(ALL_CONTROLLERS)})" in text
    assert "MODULE:ATTR" in text


def test_help_follows_the_catalogue(monkeypatch):
    # A controller added to the catalogue appears in every command's help, tune's too.
    import mwip.control.catalog as catalog
    from mwip.cli.parser import build_parser

    monkeypatch.setenv("COLUMNS", "1000")
    monkeypatch.setattr(catalog, "ALL_CONTROLLERS", (*catalog.ALL_CONTROLLERS, "new-one"))
    parser = build_parser()
    for command in (*HELP, ("tune",)):
        p = parser
        for word in command:
            p = next(a for a in p._actions if a.dest in ("command", "firmware_command"))
            p = p.choices[word]
        assert "new-one" in " ".join(p.format_help().split()), command


def _arm_build_tools_only(tmp_path: Path) -> str:
    """A PATH holding the Cortex-M3 build tools and nothing else (no qemu-system-arm)."""
    from mwip.firmware import TARGETS

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for exe, _ in TARGETS["cortex-m3"].build_tools:
        (bin_dir / exe).symlink_to(shutil.which(exe))
    return str(bin_dir)


@pytest.mark.needs_tools("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm")
def test_firmware_build_needs_the_compiler_only_and_pil_names_the_emulator(tmp_path):
    env = dict(os.environ, PATH=_arm_build_tools_only(tmp_path))
    work = tmp_path / "work"
    work.mkdir()

    def mwip(*args):
        return subprocess.run([*MWIP, "firmware", *args], capture_output=True, text=True,
                              cwd=work, env=env, timeout=300, check=False)  # fmt: skip

    built = mwip("build", "--target", "cortex-m3", "--controller", "dscndo", "--out", "fw")
    assert built.returncode == 0, built.stderr
    assert (work / "fw" / "firmware.elf").is_file()
    before = snapshot(work)
    pil = mwip("pil", "--target", "cortex-m3", "--controller", "dscndo", "--out", "fw2")
    lines = pil.stderr.strip().splitlines()
    assert pil.returncode == 2 and len(lines) == 1 and "Traceback" not in pil.stderr
    assert lines[0].startswith("mwip firmware: error: target cortex-m3: to build for and run "
                               "on it needs qemu-system-arm, not found on PATH")  # fmt: skip
    assert snapshot(work) == before


def test_the_tools_of_a_build_and_of_a_run():
    from mwip.firmware import TARGETS
    from mwip.firmware._targets import require_tools  # the build's check (module docstring)

    m3 = TARGETS["cortex-m3"]
    assert "qemu-system-arm" not in [exe for exe, _ in m3.build_tools]
    assert [exe for exe, _ in m3.run_tools] == ["qemu-system-arm"]
    assert m3.tools == m3.build_tools + m3.run_tools
    with pytest.raises(ValueError, match="stage = 'flash'"):
        require_tools(m3, "flash")
