"""Scenario files: typed, frozen, unknown keys refused, one-line errors with status 2."""

import tomllib
from pathlib import Path

import pydantic
import pytest

from scenarios import ScenarioError, load_scenario, parse_scenario
from tests.conftest import oemtwin

SMOKE = Path(__file__).resolve().parents[1] / "scenarios" / "smoke.toml"


def smoke_data():
    return tomllib.loads(SMOKE.read_text())


def test_builtin_scenarios_load_by_name():
    paper = load_scenario("paper-simulation")
    assert paper.oems.count == 10 and paper.targets.count == 10
    assert paper.moving_obstacles.count == 100
    assert paper.map.width_mm == 27.66 and paper.map.height_mm == 15.13
    assert paper.oems.max_speed_mm_s == 0.4 and paper.moving_obstacles.wander_rate == 0.02
    assert paper.modules.pathfinding.rate_hz == 2.0 and paper.modules.stage_planning.rate_hz == 0.2
    assert load_scenario("smoke").name == "smoke"


def test_scenarios_are_frozen():
    scenario = load_scenario("smoke")
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        scenario.oems.count = 3  # type: ignore[misc]


def test_misspelt_key_names_path_and_suggests():
    data = smoke_data()
    data["oems"]["max_sped_mm_s"] = 0.3
    with pytest.raises(ScenarioError, match=r"oems\.max_sped_mm_s: unknown key; did you mean 'oems\.max_speed_mm_s'\?"):
        parse_scenario(data, "x.toml")


@pytest.mark.parametrize(
    ("edit", "expected"),
    [
        (lambda d: d["oems"].__setitem__("count", "ten"), r"oems\.count: .*integer"),
        (lambda d: d["oems"].__setitem__("max_speed_mm_s", -1.0), r"oems\.max_speed_mm_s: .*greater than 0"),
        (lambda d: d["targets"].pop("count"), r"targets\.count: Field required"),
        (lambda d: d["modules"].__setitem__("kinematics", {"rate_hz": 300.0})
         if "modules" in d else d.__setitem__("modules", {"kinematics": {"rate_hz": 300.0}}),
         r"whole ticks"),
    ],
)
def test_bad_values_name_the_field(edit, expected):
    data = smoke_data()
    edit(data)
    with pytest.raises(ScenarioError, match=expected):
        parse_scenario(data, "x.toml")


def run_cli(*args, cwd=None):
    return oemtwin(*args, cwd=cwd, timeout=120)


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ("name = 'x'\n[oems\ncount = 1\n", "malformed TOML"),
        (SMOKE.read_text().replace("[targets]\ncount = 2", "[targets]\ncont = 2"),
         "targets.cont: unknown key; did you mean 'targets.count'?"),
    ],
)
def test_cli_bad_scenario_exits_2_with_one_line(tmp_path, content, expected):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    out = tmp_path / "run"
    result = run_cli("run", str(path), "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0] and str(path) in lines[0]
    assert "Traceback" not in result.stderr
    assert not out.exists()


def test_cli_missing_file_exits_2(tmp_path):
    result = run_cli("run", str(tmp_path / "nope.toml"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"oemtwin: {tmp_path / 'nope.toml'}: no such scenario file"]


def test_cli_bad_option_exits_2():
    result = run_cli("sweep", "smoke", "--repeats", "0", "--out", "x")
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1


def test_whole_frame_every_enters_the_hash_only_where_it_changes_the_run():
    """Without vision the setting changes nothing, and 1 is how every version before it ran:
    neither changes a scenario's hash (nor its records'); another value with vision does."""
    from scenarios import scenario_sha256
    from twin.grid import with_overrides

    truth = load_scenario("paper-on-device")
    assert scenario_sha256(with_overrides(truth, {"vision.whole_frame_every": 3})) == \
        scenario_sha256(truth)
    vision = with_overrides(truth, {"perception": "vision"})
    every = {n: scenario_sha256(with_overrides(vision, {"vision.whole_frame_every": n}))
             for n in (1, 8)}
    assert every[8] == scenario_sha256(vision) != every[1]
