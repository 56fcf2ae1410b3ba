"""CarRacing-v3 as C-JEPA's pretraining domain: the observation transform, the action
mapping, the teacher, the episode format, collect-carracing, train-cjepa --env carracing
and the steps-to-lap bookkeeping."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from rfwm.baselines.pid import road_offsets
from rfwm.cjepa.loop import first_lap
from rfwm.cjepa.replay import Replay, align_episode
from rfwm.cli.main import main
from rfwm.observation import CARRACING_CAR, CARRACING_GRASS, CARRACING_ROAD, observation_mask, transform

pytest.importorskip("Box2D")
from rfwm.infra.model_registry import shipped_model  # noqa: E402
from rfwm.sim_bridge.robot.carracing import (  # noqa: E402
    CarRacingDomain,
    CarRacingTeacher,
    TeacherPolicy,
    carracing_transform,
    run_carracing_episode,
)

SHIPPED = shipped_model("cjepa_carracing")


@pytest.fixture(scope="module")
def env():
    e = CarRacingDomain()
    yield e
    e.close()


def test_transform_lands_in_the_robot_image_space(env, rng):
    """CarRacing frames and the robot camera map to the same palette, size and car marker."""
    obs, info = env.reset(seed=3)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    colours = {tuple(c) for c in obs.reshape(-1, 3)}
    assert colours <= {CARRACING_ROAD, CARRACING_GRASS, CARRACING_CAR}
    robot_like = transform(rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    car_rows, car_cols = np.nonzero(np.all(obs == CARRACING_CAR, axis=-1))
    r_rows, r_cols = np.nonzero(np.all(robot_like == CARRACING_CAR, axis=-1))
    assert (car_rows.min(), car_cols.min()) == (r_rows.min(), r_cols.min())
    # at the start the road is ahead of the car, a good part of the view wide
    mask = observation_mask(obs)
    car = np.all(obs == CARRACING_CAR, axis=-1)
    assert np.array_equal(mask[~car], info["mask"][~car])
    assert 0.25 < mask[:40].mean() < 0.9
    assert abs(road_offsets(info["mask"])[0]) < 0.35
    # a raw frame with no road gives no road
    assert not observation_mask(carracing_transform(np.full((96, 96, 3), (102, 204, 102), np.uint8)))[:50].any()


def test_actions_turn_the_view_as_the_robot_does(env):
    """Steer right (1) moves the road to the left of the view, as on the robot; 2 mirrors it."""
    offsets = {}
    for a in (1, 2):
        env.reset(seed=0)
        for _ in range(12):
            env.step(3)
        for _ in range(8):
            _, _, _, _, info = env.step(a)
        offsets[a] = road_offsets(info["mask"])[1]
    assert offsets[1] < -0.2 and offsets[2] > 0.2


def test_teacher_episode_record(env):
    rec = run_carracing_episode(env, TeacherPolicy(np.random.default_rng(0)), seed=1, max_steps=300)
    t = int(rec["steps"])
    assert t == 300 and rec["obs"].shape == (t + 1, 64, 64, 3)
    assert rec["action"].shape == rec["expert_action"].shape == rec["reward"].shape == (t,)
    assert 0.1 < float(rec["lap_completion"]) < 1.0 and str(rec["termination"]) == "max_steps"
    assert rec["reward"].sum() > 0  # visits tiles faster than the frame penalty
    np.testing.assert_array_equal(rec["action"], rec["expert_action"])  # epsilon 0: it is the teacher
    ep = align_episode(rec)
    assert ep["obs"].shape[0] == t + 1 and ep["expert"][-1] == -1


@pytest.mark.slow
def test_off_road_terminates(env):
    class Left:
        def reset(self):
            pass

        def act(self, obs, info):
            return 2 if info["speed"] > 5 else 3

    rec = run_carracing_episode(env, Left(), seed=2, max_steps=800)
    assert str(rec["termination"]) == "off_road" and bool(rec["terminated"][-1])


def test_teacher_rules():
    t = CarRacingTeacher()
    mask = np.zeros((64, 64), bool)
    mask[:, 40:60] = True  # road to the right
    assert t.act(mask, 10.0) == 1
    assert t.act(mask[:, ::-1], 10.0) == 2
    mask[:] = False
    mask[:, 22:42] = True
    assert t.act(mask, 5.0) == 3 and t.act(mask, 50.0) == 0
    assert t.act(np.zeros((64, 64), bool), 30.0) == 4


def test_first_lap_bookkeeping():
    eps = [
        {"update": 250, "steps": 400, "lap_completion": 0.3},
        {"update": 500, "steps": 1700, "lap_completion": 1.0},
        {"update": 750, "steps": 1600, "lap_completion": 1.0},
    ]
    assert first_lap(eps, 3000) == {"env_steps": 5100, "update": 500, "policy_episodes": 2}
    assert first_lap(eps[:1], 3000) is None


@pytest.mark.slow
def test_collect_and_train_cli(tmp_path):
    runner = CliRunner()
    data = tmp_path / "cr"
    r = runner.invoke(
        main, ["collect-carracing", "--episodes", "2", "--max-steps", "60", "-o", str(data), "--seed", "5"]
    )
    assert r.exit_code == 0, r.output
    assert len(list(data.glob("episode_*.npz"))) == 2 and (data / "collect.json").exists()
    assert Replay().add_dir(data) == 2
    # same directory, other config: refused
    r = runner.invoke(main, ["collect-carracing", "--episodes", "2", "--max-steps", "70", "-o", str(data)])
    assert r.exit_code == 2 and "another config" in r.output
    r = runner.invoke(main, ["collect-carracing", "--episodes", "0", "-o", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--episodes" in r.output
    out = tmp_path / "m.pt"
    r = runner.invoke(
        main,
        [
            "train-cjepa",
            "--env",
            "carracing",
            "--data",
            str(data),
            "-o",
            str(out),
            "--updates",
            "4",
            "--collect-every",
            "2",
            "--max-steps",
            "40",
            "--seq",
            "16",
            "--batch",
            "2",
            "--threads",
            "1",
            "--stop-at-lap",
        ],
    )
    assert r.exit_code == 0, r.output
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["params"]["env"] == "carracing" and res["params"]["stop_at_lap"]
    steps = sum(e["steps"] for e in json.loads((data / "index.json").read_text()).values())
    assert res["results"]["data_env_steps"] == steps and res["results"]["steps_to_lap"] is None
    assert len(res["results"]["policy_episodes"]) == 2


@pytest.mark.slow
def test_shipped_pretrained_model_drives_carracing(env):
    """The shipped CarRacing-pretrained C-JEPA follows the CarRacing road on an unseen track."""
    from rfwm.cjepa.agent import CJEPAPolicy
    from rfwm.cjepa.trainer import model_from_checkpoint

    model, _ = model_from_checkpoint(SHIPPED)
    rec = run_carracing_episode(env, CJEPAPolicy(model), seed=777, max_steps=250)
    assert str(rec["termination"]) == "max_steps" and float(rec["lap_completion"]) > 0.15


@pytest.mark.slow
def test_transfer_study_end_to_end(cache, tmp_path):
    """Both arms run as `train-cjepa --stop-at-lap` subprocesses; rows, CSV and plot are
    written; a re-run keeps the finished runs; bad arguments exit with status 2."""
    runner = CliRunner()
    data = tmp_path / "e1"
    r = runner.invoke(main, ["collect", "--episodes", "1", "--max-steps", "40", "--spacing", "0.4", "-o", str(data)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "study"
    args = [
        "transfer-study",
        "--data",
        str(data),
        "-o",
        str(out),
        "--seeds",
        "0",
        "--updates",
        "2",
        "--collect-every",
        "1",
        "--max-steps",
        "20",
        "--spacing",
        "0.4",
        "--threads",
        "1",
    ]
    r = runner.invoke(main, args)
    assert r.exit_code == 0, r.output
    res = json.loads((out / "transfer.json").read_text())
    rows = res["results"]["rows"]
    assert [(row["arm"], row["seed"]) for row in rows] == [("scratch", 0), ("pretrained", 0)]
    assert all(row["env_steps_to_lap"] is None and row["policy_episodes"] == 2 for row in rows)
    init = json.loads((out / "pretrained_s0" / "cjepa.json").read_text())["params"]["init"]
    assert init.endswith("cjepa_carracing.pt")
    assert (out / "transfer.csv").read_text().count("\n") == 3 and (out / "transfer.png").exists()
    mtime = (out / "scratch_s0" / "cjepa.pt").stat().st_mtime
    r = runner.invoke(main, args)
    assert r.exit_code == 0 and (out / "scratch_s0" / "cjepa.pt").stat().st_mtime == mtime
    r = runner.invoke(main, args[:-8] + ["--pretrained", str(tmp_path / "none.pt")])
    assert r.exit_code == 2 and "none.pt" in r.output
    r = runner.invoke(main, ["transfer-study", "--data", str(tmp_path), "-o", str(out)])
    assert r.exit_code == 2 and "episode_" in r.output
