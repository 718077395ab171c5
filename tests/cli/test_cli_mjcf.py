"""``mwip mjcf`` writes the model MuJoCo's viewer opens; ``mwip --version``."""

import pytest

import mwip
from _cli_helpers import run, snapshot


def test_version():
    done = run("--version", cwd=".")
    assert done.returncode == 0
    assert done.stdout.strip() == f"mwip {mwip.__version__}"


def test_mjcf_is_the_model_the_mujoco_plant_runs(tmp_path):
    mujoco = pytest.importorskip("mujoco")
    from mwip.mujoco.plant import mjcf
    from mwip.plant.cases import get_case

    done = run("mjcf", "--case", "case2", "--out", "robot.xml", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    text = (tmp_path / "robot.xml").read_text()
    case = get_case("case2")
    assert text == mjcf(case.plant, case.slope)
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "robot.xml"))
    assert model.nbody >= 4  # world, ground frame, body, two wheels
    assert "python -m mujoco.viewer --mjcf robot.xml" in done.stdout


def test_mjcf_of_the_robot_as_built_carries_its_rotors(tmp_path):
    pytest.importorskip("mujoco")
    from mwip.mujoco.plant import mjcf
    from mwip.plant.cases import get_case
    from mwip.sim.protocol import load_protocol

    scenario = tmp_path / "s.toml"
    scenario.write_text('[protocol]\nrobot = "reference-gearmotor"\n')
    done = run("mjcf", "--scenario", scenario, "--out", "built.xml", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    case = get_case("case0")
    built = load_protocol(scenario).as_built(case.plant)
    assert (tmp_path / "built.xml").read_text() == mjcf(built, case.slope)
    assert (tmp_path / "built.xml").read_text() != mjcf(case.plant, case.slope)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--out", "robot.txt"), "--out robot.txt: must end in .xml"),
        (("--out", "./both.xml", "--scenario", "both.xml"), "is the --scenario file"),
        (("--out", "old.xml"), "--out old.xml: already exists; use --force"),
        (("--out", "r.xml", "--case", "custom"), "--case custom needs a --scenario file"),
    ],
)
def test_mjcf_refuses_bad_outputs_and_changes_nothing(tmp_path, args, message):
    (tmp_path / "both.xml").write_text("[protocol]\n")
    (tmp_path / "old.xml").write_text("<mujoco/>")
    before = snapshot(tmp_path)
    done = run("mjcf", *args, cwd=tmp_path)
    assert done.returncode == 2
    assert message in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "Traceback" not in done.stderr
    assert snapshot(tmp_path) == before
