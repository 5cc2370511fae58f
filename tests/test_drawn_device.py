"""A device drawn as an image, with OEMs and targets placed by hand (``[map] image``,
``oems.start_um``, ``targets.positions_um``): the maps that the deadlock tests need."""

import json
import re

import cv2
import numpy as np

from tests.conftest import oemtwin

WIDTH_MM, HEIGHT_MM, RESOLUTION_UM = 4.0, 2.0, 10.0


def corridor_image(path):
    """A 4 mm x 2 mm device, 400 x 200 px at 10 um a pixel: walls all round and a wall across
    the middle with one gap (the corridor) between its two halves."""
    image = np.full((200, 400), 255, np.uint8)
    image[:10], image[-10:], image[:, :10], image[:, -10:] = 0, 0, 0, 0
    image[:, 195:205] = 0
    image[70:130, 195:205] = 255  # the gap: 600 um
    cv2.imwrite(str(path), image)


SCENARIO = f"""
name = "corridor"
time_limit_s = 300.0

[map]
width_mm = {WIDTH_MM}
height_mm = {HEIGHT_MM}
resolution_um = {RESOLUTION_UM}
image = "corridor.png"

[oems]
count = 2
max_acceleration_mm_s2 = 0.4
max_speed_mm_s = 0.4
max_angular_acceleration_rad_s2 = 4.0
max_angular_speed_rad_s = 4.0
start_um = [[600.0, 1000.0], [3400.0, 1000.0]]

[targets]
count = 2
positions_um = [[3000.0, 1500.0], [1000.0, 500.0]]

[moving_obstacles]
count = 0
max_acceleration_mm_s2 = 0.1
max_speed_mm_s = 0.1
max_angular_acceleration_rad_s2 = 0.1
max_angular_speed_rad_s = 0.1

[stage]
max_acceleration_mm_s2 = 5.0
max_speed_mm_s = 5.0

[areas.dropoff]
center_mm = [3.0, 0.6]
size_mm = [0.6, 0.6]

[areas.parking]
center_mm = [1.0, 1.5]
size_mm = [0.8, 0.6]

[pathfinding]
roadmap_milestones = 400
"""


def write_scenario(tmp_path, text=SCENARIO):
    corridor_image(tmp_path / "corridor.png")
    path = tmp_path / "corridor.toml"
    path.write_text(text)
    return path


def test_a_drawn_device_with_oems_and_targets_placed_by_hand(tmp_path):
    scenario = write_scenario(tmp_path)
    out = tmp_path / "run"
    result = oemtwin("run", str(scenario), "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    obstacles = cv2.imread(str(out / "map.png"), cv2.IMREAD_UNCHANGED).astype(bool)
    drawn = cv2.imread(str(tmp_path / "corridor.png"), cv2.IMREAD_GRAYSCALE) < 128
    assert (obstacles == drawn[::-1]).all()  # the map's row 0 is the image's bottom row
    rows = np.loadtxt(out / "trajectories.csv", delimiter=",", skiprows=1)
    first = rows[rows[:, 0] == 0.0]
    assert first[:, 2:4].tolist() == [[600.0, 1000.0], [3400.0, 1000.0]]
    description = json.loads((out / "map.json").read_text())
    assert description["targets_um"] == [[3000.0, 1500.0], [1000.0, 500.0]]
    record = json.loads((out / "result.json").read_text())
    # both OEMs cross the middle wall through its gap, each to its target, and park
    assert record["metrics"]["task_success_rate"] == 100.0, record["oems"]
    for oem in (0, 1):
        xs = rows[rows[:, 1] == oem][:, 2]
        assert xs.min() < 1950 and xs.max() > 2050


def test_a_drawn_device_that_cannot_be_used_is_one_line(tmp_path):
    def refused(text, message, image=True):
        folder = tmp_path / str(len(list(tmp_path.iterdir())))
        folder.mkdir()
        scenario = write_scenario(folder, text)
        if not image:
            (folder / "corridor.png").unlink()
        result = oemtwin("run", str(scenario), "--out", str(folder / "out"), "--quiet")
        assert result.returncode == 2, result.stderr
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
        assert not (folder / "out").exists()

    refused(SCENARIO, "map.image:", image=False)
    refused(SCENARIO.replace('image = "corridor.png"', 'image = "corridor.toml"'),
            "not an image that OpenCV can read")
    refused(SCENARIO.replace("[3400.0, 1000.0]", "[2000.0, 300.0]"),
            "oems.start_um[1]: (2000.0, 300.0) um: the OEM would overlap")
    refused(SCENARIO.replace("start_um = [[600.0, 1000.0], [3400.0, 1000.0]]",
                             "start_um = [[600.0, 1000.0]]"), "oems.start_um: 1 places for 2")
    refused(SCENARIO.replace("[1000.0, 500.0]]", "[9000.0, 500.0]]"),
            "targets.positions_um: (9000.0, 500.0) um lies outside the map")


def one_oem_corridor(tmp_path):
    """Two OEMs must both go through a corridor 320 um wide (an OEM and its pattern need 250)
    in a wall 1.6 mm thick: collect on each side, drop off on the right, park on the left."""
    image = walled_image()
    image[:, 120:280] = 0
    image[84:116, 120:280] = 255
    return drawn_scenario(tmp_path, image, {
        "time_limit_s = 300.0": "time_limit_s = 600.0",
        "positions_um = [[3000.0, 1500.0], [1000.0, 500.0]]":
            "positions_um = [[3400.0, 1600.0], [600.0, 400.0]]",
        "center_mm = [3.0, 0.6]": "center_mm = [3.4, 0.5]",
        "center_mm = [1.0, 1.5]": "center_mm = [0.6, 1.5]"})


def walled_image():
    """The 4 mm x 2 mm device at 10 um a pixel, walls all round, free inside."""
    image = np.full((200, 400), 255, np.uint8)
    image[:10], image[-10:], image[:, :10], image[:, -10:] = 0, 0, 0, 0
    return image


def drawn_scenario(tmp_path, image, replacements):
    """The corridor scenario with ``image`` as its device and ``replacements`` made."""
    cv2.imwrite(str(tmp_path / "corridor.png"), image)
    text = SCENARIO
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "corridor.toml"
    path.write_text(text)
    return path


def run_variants(tmp_path, scenario, variants):
    """{label: (result.json, events)} of one run of ``scenario`` a variant's extra options."""
    outcomes = {}
    for label, options in variants.items():
        out = tmp_path / label
        result = oemtwin("run", str(scenario), *options, "--out", str(out), "--quiet")
        assert result.returncode == 0, result.stderr
        events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
        outcomes[label] = (json.loads((out / "result.json").read_text()), events)
    return outcomes


def test_in_a_one_oem_corridor_the_paper_s_planner_deadlocks_and_prioritized_planning_finishes(
        tmp_path):
    outcomes = {planner: record for planner, (record, _) in run_variants(
        tmp_path, one_oem_corridor(tmp_path),
        {planner: ("--planner", planner) for planner in ("prm_star", "prioritized")}).items()}
    # The paper's planner plans each OEM alone, around the other where it stands: the OEM
    # behind waits for a path that the one ahead blocks, and is failed after the stall timeout.
    paper = outcomes["prm_star"]
    assert [o["failure_cause"] for o in paper["oems"]].count("unreachable_destination") == 1
    assert paper["metrics"]["time_s"] > 240  # the stall timeout passed first
    # the record says why its path queries failed: the OEM's start, its goal or the roadmap,
    # and the phase of its task then; the reasons add up to the failures
    reasons = paper["pathfinding"]["failure_reasons"]
    assert sum(reasons.values()) == paper["pathfinding"]["failures"] > 0
    assert all(re.fullmatch(r"(start|goal|graph|none):(to_target|to_dropoff|to_parking)", key)
               for key in reasons), reasons
    together = outcomes["prioritized"]
    assert together["metrics"]["task_success_rate"] == 100.0
    assert together["metrics"]["time_s"] < 0.25 * paper["metrics"]["time_s"]


def parking_pocket(tmp_path):
    """A parking pocket one OEM wide (320 um) and 980 um deep above an open hall, two slots
    in it one behind the other; two OEMs without targets park from the hall, the first
    nearer to the pocket."""
    image = walled_image()
    image[:100, :184] = 0  # image row 0 is the map's top: the pocket spans y 1000-1990 um
    image[:100, 216:] = 0
    return drawn_scenario(tmp_path, image, {
        "time_limit_s = 300.0": "time_limit_s = 400.0",
        "start_um = [[600.0, 1000.0], [3400.0, 1000.0]]":
            "start_um = [[1500.0, 600.0], [3300.0, 400.0]]",
        "[targets]\ncount = 2\npositions_um = [[3000.0, 1500.0], [1000.0, 500.0]]":
            "[targets]\ncount = 0",
        "center_mm = [3.0, 0.6]": "center_mm = [0.6, 0.5]",
        "[areas.parking]\ncenter_mm = [1.0, 1.5]\nsize_mm = [0.8, 0.6]":
            "[areas.parking]\ncenter_mm = [2.0, 1.5]\nsize_mm = [0.32, 0.98]\n"
            "slot_spacing_um = 400.0"})


def test_in_a_parking_pocket_the_nearest_slot_walls_in_the_other_and_keep_open_does_not(
        tmp_path):
    outcomes = {order: (record, {e["oem"]: e["slot"] for e in events if e["event"] == "parked"})
                for order, (record, events) in run_variants(
                    tmp_path, parking_pocket(tmp_path),
                    {order: ("--set", f"areas.parking.order={order!r}")
                     for order in ("nearest", "keep_open")}).items()}
    # nearest first: the first OEM takes the pocket's mouth and walls in the deep slot
    paper, parked = outcomes["nearest"]
    assert parked == {0: 0} and paper["oems"][1]["outcome"] == "failure"
    together, parked = outcomes["keep_open"]
    assert together["metrics"]["task_success_rate"] == 100.0
    assert parked == {0: 1, 1: 0}  # the first OEM goes deep, the second parks behind it


def corridor_with_siding(tmp_path):
    """2.6 mm x 1.4 mm, one projector field: two halls joined by a corridor one OEM wide
    (y 540-860 um) through a block 1 mm long, a siding above its middle. Both targets lie
    in the right hall, the drop-off in the left, parking in the right: the OEM that starts
    right brings its cargo left while the other is on its way right."""
    image = np.full((140, 260), 255, np.uint8)
    image[:10], image[-10:], image[:, :10], image[:, -10:] = 0, 0, 0, 0
    image[:, 80:180] = 0
    image[54:86, 80:180] = 255  # the corridor
    image[14:54, 110:150] = 255  # the siding, x 1100-1500 um, y 860-1260 um
    return drawn_scenario(tmp_path, image, {
        "width_mm = 4.0": "width_mm = 2.6", "height_mm = 2.0": "height_mm = 1.4",
        "time_limit_s = 300.0": "time_limit_s = 600.0",
        "start_um = [[600.0, 1000.0], [3400.0, 1000.0]]":
            "start_um = [[450.0, 700.0], [2150.0, 700.0]]",
        "positions_um = [[3000.0, 1500.0], [1000.0, 500.0]]":
            "positions_um = [[2000.0, 1150.0], [2350.0, 1000.0]]",
        "center_mm = [3.0, 0.6]\nsize_mm = [0.6, 0.6]": "center_mm = [0.45, 1.05]\nsize_mm = [0.5, 0.4]",
        "center_mm = [1.0, 1.5]\nsize_mm = [0.8, 0.6]":
            "center_mm = [2.15, 0.35]\nsize_mm = [0.6, 0.4]\nslot_spacing_um = 300.0"})


def test_two_oems_that_must_pass_in_a_corridor_deadlock_one_by_one_and_yielding_lets_them(
        tmp_path):
    slack = ("--set", "pathfinding.start_slack_px=1")
    outcomes = run_variants(tmp_path, corridor_with_siding(tmp_path), {
        "prm_star": ("--planner", "prm_star", *slack),
        "prioritized": ("--planner", "prioritized", *slack),
        "yielding": ("--planner", "yielding", *slack)})
    for planner in ("prm_star", "prioritized"):  # each waits for a way that the other blocks
        record = outcomes[planner][0]
        causes = [o["failure_cause"] for o in record["oems"]]
        assert causes == ["unreachable_destination"] * 2, (planner, causes)
        assert record["metrics"]["time_s"] > 240  # the stall timeout
    record = outcomes["yielding"][0]
    assert record["metrics"]["task_success_rate"] == 100.0
    assert record["metrics"]["time_s"] < 60


def drifting_parking(tmp_path):
    """The DEP twin with a strong drift (20 um/s): OEM 0 starts on the parking area's only
    slot and parks at once, inside the projector field; OEM 1 works a target meanwhile."""
    return drawn_scenario(tmp_path, walled_image(), {
        'name = "corridor"': 'name = "drifting"\nphysics = "dep"\ncalibration = "truth"',
        "time_limit_s = 300.0": "time_limit_s = 60.0",
        "start_um = [[600.0, 1000.0], [3400.0, 1000.0]]":
            "start_um = [[2000.0, 1500.0], [3000.0, 1200.0]]",
        "[targets]\ncount = 2\npositions_um = [[3000.0, 1500.0], [1000.0, 500.0]]":
            "[targets]\ncount = 1\npositions_um = [[3400.0, 600.0]]",
        "center_mm = [1.0, 1.5]": "center_mm = [2.0, 1.5]",
        "[pathfinding]": "[dep]\ndrift_speed_um_s = 20.0\n\n[pathfinding]"})


def test_a_parked_oem_drifts_into_the_device_unless_the_loop_holds_it(tmp_path):
    outcomes = run_variants(tmp_path, drifting_parking(tmp_path), {
        "let go": (), "held": ("--set", "areas.parking.hold=true")})
    travel_um = {}
    for label, (_record, events) in outcomes.items():
        assert next(e for e in events if e["event"] == "parked") == {
            "event": "parked", "oem": 0, "slot": 0, "t_s": 0.0}
        rows = np.loadtxt(tmp_path / label / "trajectories.csv", delimiter=",", skiprows=1)
        xy = rows[rows[:, 1] == 0][:, 2:4]
        travel_um[label] = float(np.linalg.norm(xy - xy[0], axis=1).max())
    assert travel_um["let go"] > 500  # the paper's loop lets it go: the flow carries it off
    # its trap holds it on its slot (the drag of the flow offsets it in the trap by ~8 um)
    assert travel_um["held"] < 25
