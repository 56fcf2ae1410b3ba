"""User scene files: the format, its validation, the shipped examples, and the commands that
take --scene (the PyBullet world and, in one slow test, a ray-traced closed loop on a tiny scene)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.cli.main import main
from rfwm.experiments.scenarios import get_scenario
from rfwm.infra.errors import InputError
from rfwm.sim_bridge.radio.config import RadioConfig
from rfwm.sim_bridge.scene.description import default_scene
from rfwm.sim_bridge.scene.examples import EXAMPLES, YARD
from rfwm.sim_bridge.scene.road import rounded_polygon, rounded_rectangle
from rfwm.sim_bridge.scene.scene_file import load_scene_file, parse_scene_text

TINY = """\
format = "rfwm-scene-file"
version = 1
name = "tiny"

[radio]
carrier_hz = 3.5e9
subcarriers = 4

[array]
rows = 1
cols = 2

[ground]
size = [8.0, 6.0]

[road]
corners = [[-1.5, -1.0], [1.5, -1.0], [1.5, 1.0], [-1.5, 1.0]]
corner_radius = 0.7
width = 0.5

[[objects]]
name = "wall"
center = [0.0, -2.5, 1.0]
size = [6.0, 0.2, 2.0]
material = "concrete"

[[ap_sites]]
name = "ap"
position = [-3.0, 2.0, 3.0]
azimuth_deg = -30.0
downtilt_deg = 20.0
"""


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def test_the_yard_file_is_the_built_in_scene():
    user = parse_scene_text(YARD, "yard")
    assert user.scene.hash() == default_scene().hash()  # the same description: the same cached atlas
    assert user.radio == RadioConfig()


def test_rounded_polygon_of_a_rectangle_is_the_rounded_rectangle():
    corners = [(-4.5, -2.5), (4.5, -2.5), (4.5, 2.5), (-4.5, 2.5)]
    np.testing.assert_array_equal(rounded_polygon(corners, 1.5), rounded_rectangle(9.0, 5.0, 1.5, spacing=0.05))


def test_hall_example_differs_in_road_and_ap_layout():
    hall, yard = parse_scene_text(EXAMPLES["hall"], "hall"), parse_scene_text(YARD, "yard")
    assert hall.radio.carrier_hz == 3.5e9 and hall.radio.ap_spacing_m == pytest.approx(0.5 * 299_792_458 / 3.5e9)
    assert len(hall.scene.road.points) != len(yard.scene.road.points)
    assert hall.scene.road.length == pytest.approx(32.39, abs=0.01)
    assert [a.name for a in hall.scene.ap_sites] == ["ap_w", "ap_se", "ap_ceiling"]
    ap_w = hall.scene.ap_sites[0]  # azimuth 0 (east), 20 degrees down
    d = np.subtract(ap_w.look_at, ap_w.position)
    assert math.degrees(math.atan2(-d[2], d[0])) == pytest.approx(20.0) and abs(d[1]) < 1e-9


def test_json_scene_file_reads_as_the_toml(tmp_path):
    import tomllib

    p = tmp_path / "hall.json"
    p.write_text(json.dumps(tomllib.loads(EXAMPLES["hall"])))
    assert load_scene_file(p).scene.hash() == parse_scene_text(EXAMPLES["hall"]).scene.hash()


@pytest.mark.parametrize(
    "old,new,message",
    [
        ("width = 0.5 ", "width = 2.0 ", "road.width must be in [0.3, 1], got 2.0"),
        ('material = "brick"', 'material = "steel"', "objects[0].material must be one of concrete, brick"),
        ("version = 1", "version = 2", "version must be 1"),
        ("rows = 2 ", "rows = 0 ", "array.rows must be in [1, 16], got 0"),
        ("carrier_hz = 2.14e9", "carrier_hz = 2e12", "radio.carrier_hz must be in [1e+08, 1e+11]"),
        ("corner_radius = 1.5", "corner_radius = 3.0", "road.corner_radius is too large for the edge"),
        (
            "[-4.5, -2.5], [4.5, -2.5], [4.5, 2.5], [-4.5, 2.5]",
            "[-4.5, -2.5], [-4.5, 2.5], [4.5, 2.5], [4.5, -2.5]",
            "road.corners must run counter-clockwise",
        ),
        ("center = [0.0, 0.0, 1.0]", "center = [0.0, -2.5, 1.0]", "objects[4] must keep 0.1 m from the road's edge"),
        ("markers = 20", "markers = 20\nlanes = 2", "road.lanes is not a scene-file field"),
        ("look_at = [2.0, 0.0, 0.0]", "", "ap_sites[2] needs either look_at or azimuth_deg"),
        ('name = "crate_2"', 'name = "crate_1"', "objects names must be unique"),
        ("size = [24.0, 20.0]", "size = [9.0, 20.0]", "road.corners must keep the road on the ground"),
    ],
)
def test_validation_names_the_field_and_the_range(old, new, message):
    assert old in YARD
    with pytest.raises(InputError) as e:
        parse_scene_text(YARD.replace(old, new, 1), "scene.toml")
    assert str(e.value).startswith("scene.toml: ") and message in str(e.value), str(e.value)


def test_bad_files_are_one_line_errors(tmp_path):
    (tmp_path / "x.toml").write_text("format = [")
    for path, message in ((tmp_path / "x.toml", "not a TOML scene file"), (tmp_path / "none.toml", "no such")):
        with pytest.raises(InputError, match=message):
            load_scene_file(path)


def test_scenarios_run_on_a_user_scene(tmp_path):
    (tmp_path / "tiny.toml").write_text(TINY)
    e1 = get_scenario("E1", scene_file=tmp_path / "tiny.toml")
    assert e1.scene.name == "tiny" and e1.radio.carrier_hz == 3.5e9 and e1.radio.n_ap_antennas == 2
    e4 = get_scenario("E4", 2.6e9, scene_file=tmp_path / "tiny.toml")  # the carrier shift keeps the array
    assert e4.radio.carrier_hz == 2.6e9 and e4.radio.ap_spacing_m == e1.radio.ap_spacing_m
    with pytest.raises(InputError, match="scatterers placed for the built-in yard"):
        get_scenario("E2", scene_file=tmp_path / "tiny.toml")


def test_scene_template_and_scene_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = _run("scene", "--template")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "scene.toml").read_text() == YARD
    again = _run("scene", "--template")
    assert again.exit_code == 2 and "scene.toml: already exists; pass --force" in again.output
    assert _run("scene", "--template", "--example", "hall", "-o", "hall.toml").exit_code == 0
    r = _run("scene", "--scene", "hall.toml", "-o", "hall.json")
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "hall.json").read_text())["name"] == "hall"
    bad = _run("scene", "--scene", "missing.toml")
    assert bad.exit_code == 2 and "missing.toml: no such scene file" in bad.output


def test_the_robot_world_is_built_from_a_user_scene(tmp_path):
    from rfwm.sim_bridge.robot.world import RobotWorld

    user = parse_scene_text(EXAMPLES["hall"], "hall")
    world = RobotWorld(user.scene)
    try:
        assert len(world.boxes) == len(user.scene.boxes)
        xy, heading = user.scene.road.point_at(0.0)
        world.reset(float(xy[0]), float(xy[1]), float(heading))
        for _ in range(10):
            world.step(0.3, 0.0)
        assert np.linalg.norm(world.pose()[:2] - xy) > 0.05  # it drives on the hall's ground
        assert world.render().shape == (64, 64, 3)
    finally:
        world.close()


@pytest.mark.slow
def test_closed_loop_on_a_ray_traced_user_scene(tmp_path, cache, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "tiny.toml").write_text(TINY)
    args = ["closed-loop", "--scene", "tiny.toml", "--controller", "pid", "--max-steps", "30", "--spacing", "1.0"]
    r = _run(*args)
    assert r.exit_code == 0, r.output
    run = tmp_path / "runs" / "tiny-E1" / "pid_s0"
    config = json.loads((run / "config.json").read_text())
    assert config["scene"] == "tiny.toml" and config["spec"]["scene"] == "tiny.toml"
    assert json.loads((run / "metrics.json").read_text())["steps"] == 30
    r = _run("channel", "--scene", "tiny.toml", "--laps", "0.2", "--spacing", "1.0")
    assert r.exit_code == 0, r.output
    with np.load(tmp_path / "csi_tiny_e1.npz") as z:
        assert z["csi"].shape[1:] == (1, 2, 4)  # one AP site, a 1 x 2 array, 4 subcarriers
