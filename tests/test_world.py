"""The PyBullet robot world and the gymnasium environment (real physics, real camera, real atlas)."""

import json

import gymnasium as gym
import numpy as np
import pytest
from click.testing import CliRunner
from gymnasium.utils.env_checker import check_env

import rfwm.sim_bridge
from rfwm.baselines.pid import discretize, road_offsets
from rfwm.cli.main import main
from rfwm.infra.constants import CONTROL_STEP_S
from rfwm.observation import CARRACING_GRASS, CARRACING_ROAD, TransformParams, render_mask, road_mask, transform
from rfwm.sim_bridge.radio.atlas import GridConfig
from rfwm.sim_bridge.robot.env import RoadLoopEnv
from rfwm.sim_bridge.robot.jetbot import (
    ACCELERATE,
    BRAKE,
    COAST,
    STEER_LEFT,
    STEER_RIGHT,
    CommandFilter,
    RobotConfig,
    wheel_speeds,
)
from rfwm.sim_bridge.robot.reward import ProgressTracker, RewardConfig
from rfwm.sim_bridge.robot.rollout import Policy, run_episode
from rfwm.sim_bridge.scene.road import Road, rounded_rectangle

GRID = GridConfig(spacing=0.4)


@pytest.fixture(scope="module")
def env(cache):
    e = RoadLoopEnv("E1", grid=GRID)
    yield e
    e.close()


@pytest.fixture(scope="module")
def env_cont(cache):
    e = RoadLoopEnv("E1", grid=GRID, action_mode="continuous", render_mode="rgb_array")
    yield e
    e.close()


# ------------------------------------------------------------------ action mapping


def test_discrete_mapping_respects_limits():
    cfg = RobotConfig()
    f = CommandFilter(cfg, CONTROL_STEP_S)
    for _ in range(200):
        v, w = f.discrete(ACCELERATE)
    assert v == pytest.approx(cfg.v_max)
    f.reset()
    v, _ = f.discrete(ACCELERATE)
    assert v == pytest.approx(cfg.accel * CONTROL_STEP_S)
    prev = f.omega
    f.discrete(STEER_LEFT)
    assert f.omega - prev == pytest.approx(cfg.steer_rate * CONTROL_STEP_S)
    for _ in range(100):
        f.discrete(STEER_LEFT)
    assert f.omega == pytest.approx(cfg.omega_max)
    for _ in range(100):
        f.discrete(STEER_RIGHT)
    assert f.omega == pytest.approx(-cfg.omega_max)
    for _ in range(100):
        f.discrete(COAST)
    assert f.omega == pytest.approx(0.0)
    v0 = f.v
    f.discrete(BRAKE)
    assert v0 - f.v == pytest.approx(min(cfg.brake_decel * CONTROL_STEP_S, v0))
    for _ in range(100):
        f.discrete(BRAKE)
    assert f.v == 0.0


def test_continuous_mapping_is_rate_limited():
    cfg = RobotConfig()
    f = CommandFilter(cfg, CONTROL_STEP_S)
    v, w = f.continuous(10.0, 10.0)
    assert v == pytest.approx(cfg.accel * CONTROL_STEP_S) and w == pytest.approx(cfg.steer_rate * CONTROL_STEP_S)
    for _ in range(300):
        v, w = f.continuous(10.0, -10.0)
    assert v == pytest.approx(cfg.v_max) and w == pytest.approx(-cfg.omega_max)
    v, _ = f.continuous(-5.0, 0.0)
    assert v == pytest.approx(cfg.v_max - cfg.brake_decel * CONTROL_STEP_S)


def test_wheel_speeds():
    cfg = RobotConfig()
    left, right = wheel_speeds(0.33, 0.0, cfg)
    assert left == right == pytest.approx(0.33 / 0.033)
    left, right = wheel_speeds(0.0, 1.0, cfg)
    assert right == -left == pytest.approx(0.08 / 0.033)


# ------------------------------------------------------------------ reward and termination


@pytest.fixture
def tracker():
    road = Road(rounded_rectangle(9.0, 5.0, 1.5, spacing=0.05), 0.25)
    markers = (np.arange(20) + 1) * road.length / 20
    return road, ProgressTracker(road, markers, laps=1)


def test_reward_for_markers_and_step_penalty(tracker):
    road, tr = tracker
    tr.reset(0.0)
    step = road.length / 20
    rewards = []
    for s in np.linspace(0.05, 1.5 * step, 12):
        xy, _ = road.point_at(s)
        rewards.append(tr.update(xy, 0.3, 0.0)[0])
    assert sum(r > 0 for r in rewards) == 1  # exactly one marker crossed
    assert sum(rewards) == pytest.approx(12 * -0.1 + 1000 / 20)
    # driving back and forth over the same marker earns nothing more
    for s in (0.9 * step, 1.2 * step, 0.8 * step, 1.3 * step):
        r, term, _, _ = tr.update(road.point_at(s)[0], 0.3, 0.0)
        assert r == pytest.approx(-0.1) and not term


def test_lap_completes_at_the_start_line(tracker):
    road, tr = tracker
    tr.reset(0.0)
    ss = np.arange(0.05, road.length + 0.2, 0.1)
    done_at = None
    for s in ss:
        r, term, reason, _ = tr.update(road.point_at(s)[0], 0.3, 0.0)
        if term:
            done_at = s
            break
    assert reason == "lap_complete" and done_at >= road.length - 1e-9
    assert tr.lap_completion == 1.0
    assert tr.total == pytest.approx(1000 - 0.1 * len(ss[ss <= done_at]))


def test_start_just_before_the_wrap_point(tracker):
    road, tr = tracker
    tr.reset(road.length - 0.01)  # a start projected a hair before s = 0
    r, _, _, _ = tr.update(road.point_at(0.02)[0], 0.3, 0.0)
    assert r == pytest.approx(-0.1)  # the finish marker is not crossed at the start


def test_failure_conditions(tracker):
    road, tr = tracker
    cfg = RewardConfig()
    xy, heading = road.point_at(1.0)
    normal = np.array([-np.sin(heading), np.cos(heading)])
    tr.reset(0.0)
    r, term, reason, lateral = tr.update(xy + 0.6 * normal, 0.3, 0.0)
    assert term and reason == "off_road" and r == pytest.approx(-0.1 - cfg.fail_penalty) and lateral > 0.5
    tr.reset(0.0)
    assert tr.update(xy, 0.3, 1.2)[2] == "overturned"
    tr.reset(0.0)
    reasons = [tr.update(road.point_at(0.01)[0], 0.0, 0.0)[2] for _ in range(cfg.grace_steps + cfg.stationary_steps)]
    assert reasons[-1] == "stationary" and reasons[-2] == ""
    tr.reset(0.0)
    tr.total = -299.95
    assert tr.update(road.point_at(0.01)[0], 0.3, 0.0)[2] == "reward_threshold"


# ------------------------------------------------------------------ observation transform


def test_transform_maps_road_and_grass():
    img = np.zeros((64, 64, 3), np.uint8)
    img[:] = (100, 190, 95)  # grass
    img[:, 20:44] = (105, 105, 108)  # road
    img[:, 31:33] = (235, 235, 235)  # marking counts as road
    mask = road_mask(img)
    assert mask[:, 20:44].all() and not mask[:, :20].any() and not mask[:, 44:].any()
    out = transform(img, TransformParams(car=False))
    assert (out[:, 25] == CARRACING_ROAD).all() and (out[:, 5] == CARRACING_GRASS).all()
    assert transform(img).shape == (64, 64, 3)
    # a darker scene (E7-like) is recovered by the gain in theta
    dark = (img * 0.3).astype(np.uint8)
    assert not road_mask(dark).all(axis=0)[25]
    assert road_mask(dark, TransformParams(gain=1 / 0.3))[:, 20:44].all()
    with pytest.raises(Exception):
        road_mask(img.astype(np.float32))


@pytest.mark.parametrize(
    "theta",
    [
        TransformParams(),
        TransformParams(car=False),
        TransformParams(gain=1 / 0.3),
        TransformParams(gain=0.7, road_s_max=0.3, road_v_min=0.4, road_v_max=0.9),
        TransformParams(gain=2.5, road_s_max=0.0, road_v_min=0.0),
    ],
)
def test_fused_transform_equals_the_numpy_path(theta, rng):
    """The per-frame numba pass of T_theta against render_mask(road_mask(...)) bit for bit:
    random images, every grey and every value near the thresholds, odd sizes."""
    grey = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, axis=1)
    near = np.stack([np.arange(256), np.arange(256), np.clip(np.arange(256) + 1, 0, 255)], 1).astype(np.uint8)
    images = [
        rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
        grey.reshape(16, 16, 3),
        near.reshape(16, 16, 3),
        rng.integers(90, 130, (37, 23, 3), dtype=np.uint8),
        np.zeros((5, 7, 3), np.uint8),
        rng.integers(0, 256, (2, 2, 3), dtype=np.uint8),
        rng.integers(0, 256, (1, 3, 3), dtype=np.uint8),
    ]
    for img in images:
        np.testing.assert_array_equal(transform(img, theta), render_mask(road_mask(img, theta), theta.car))
    batch = rng.integers(0, 256, (3, 20, 20, 3), dtype=np.uint8)  # batches take the NumPy path
    np.testing.assert_array_equal(transform(batch, theta)[1], transform(batch[1], theta))


def test_road_offsets_sign():
    mask = np.zeros((30, 30), bool)
    mask[:, 18:28] = True  # road to the right
    near, far, frac = road_offsets(mask)
    assert near > 0 and far > 0 and 0 < frac < 1
    assert discretize(np.array([0.3, -1.0]), (0.3, 0.0)) == STEER_RIGHT
    assert discretize(np.array([0.3, 1.0]), (0.3, 0.0)) == STEER_LEFT
    assert discretize(np.array([0.3, 0.0]), (0.0, 0.0)) == ACCELERATE


# ------------------------------------------------------------------ environment


def test_env_passes_the_gymnasium_checker(env, env_cont):
    check_env(env)
    check_env(env_cont)


def test_registered_id(cache):
    eid = rfwm.sim_bridge.register_env()
    assert eid in gym.registry  # already registered by importing sim_bridge
    e = gym.make("rfwm.sim_bridge:" + eid, scenario="E1", grid=GRID)
    obs, info = e.reset(seed=1)
    assert obs.shape == (64, 64, 3) and obs.dtype == np.uint8
    e.close()


def test_info_is_synchronized_with_the_atlas(env):
    obs, info = env.reset(seed=3)
    for a in [3] * 20 + [2] * 5:
        obs, r, term, trunc, info = env.step(a)
    pose = env.world.pose()
    np.testing.assert_array_equal(info["pose"], pose)
    np.testing.assert_array_equal(info["csi"], env.atlas.csi(pose[:2]))
    assert info["csi"].shape == (3, 8, 16) and info["csi"].dtype == np.complex64
    assert 0.005 <= info["target_power"] <= 1.0 and info["serving_ap"] == 0
    np.testing.assert_array_equal(obs, transform(info["camera"], env.theta))
    assert info["velocity"][0] > 0.1


def test_same_seed_same_episode(env):
    recs = [
        run_episode(env, Policy("pid-eps", env, np.random.default_rng(7)), seed=11, max_steps=120) for _ in range(2)
    ]
    for k in ("obs", "pose", "csi", "action", "reward", "target_power"):
        np.testing.assert_array_equal(recs[0][k], recs[1][k])
    other = run_episode(env, Policy("pid-eps", env, np.random.default_rng(7)), seed=12, max_steps=120)
    assert not np.array_equal(other["pose"], recs[0]["pose"])


def test_driving_off_the_road_terminates_with_the_penalty(env):
    env.reset(seed=0)
    total, reason = 0.0, None
    for t in range(400):
        _, r, term, trunc, info = env.step(STEER_LEFT if t % 2 else ACCELERATE)
        total += r
        if term:
            reason = info["termination"]
            break
    assert reason == "off_road" and r < -100


@pytest.mark.slow
def test_pid_completes_an_e1_lap(env_cont):
    rec = run_episode(env_cont, Policy("pid", env_cont, np.random.default_rng(0)), seed=0)
    assert str(rec["termination"]) == "lap_complete" and float(rec["lap_completion"]) == 1.0
    assert 60 < int(rec["steps"]) * CONTROL_STEP_S < 120
    assert float(rec["total_reward"]) > 650


def test_cli_collect_resume_and_drive(cache, tmp_path):
    out = tmp_path / "data"
    args = ["collect", "--episodes", "2", "--max-steps", "60", "--spacing", "0.4", "-o", str(out), "--seed", "5"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    with np.load(out / "episode_0001.npz", allow_pickle=False) as z:
        t = int(z["steps"])
        assert z["obs"].shape == (t + 1, 64, 64, 3) and z["csi"].shape == (t + 1, 3, 8, 16)
        assert z["action"].shape == (t,) and z["reward"].shape == (t,) and z["pose"].shape == (t + 1, 3)
        assert z["target_power"].shape == (t + 1,) and (z["terminated"] | z["truncated"])[-1]
    index = json.loads((out / "index.json").read_text())
    assert set(index) == {"0", "1"} and index["1"]["seed"] == 6
    mtime = (out / "episode_0000.npz").stat().st_mtime_ns
    res = CliRunner().invoke(main, args[:2] + ["3"] + args[3:])  # resume: one more episode
    assert res.exit_code == 0, res.output
    assert (out / "episode_0002.npz").exists() and (out / "episode_0000.npz").stat().st_mtime_ns == mtime
    res = CliRunner().invoke(main, args[:-1] + ["6"])  # another config, same dir
    assert res.exit_code == 2 and "another config" in res.output
    res = CliRunner().invoke(
        main,
        [
            "drive",
            "--controller",
            "pid-discrete",
            "--max-steps",
            "80",
            "--spacing",
            "0.4",
            "--video",
            str(tmp_path / "v.gif"),
            "--plot",
            str(tmp_path / "p.png"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(res.output[res.output.index("{") :])["steps"] == 80
    assert (tmp_path / "v.gif").read_bytes()[:3] == b"GIF" and (tmp_path / "p.png").exists()
    res = CliRunner().invoke(main, ["collect", "--controller", "dqn", "-o", str(tmp_path / "x")])
    assert res.exit_code == 2 and "valid controllers" in res.output
    for cmd in ("collect", "drive"):
        r = CliRunner().invoke(main, [cmd, "--help"])
        assert r.exit_code == 0 and "Example" in r.output


def test_ground_frame_renders_as_the_full_ground_box(env):
    """The camera draws the ground only outside the road texture (a frame of boxes); the
    frames must equal those of the full ground box under the texture, also at the
    texture's edge, where both the frame and the texture are in view."""
    from rfwm.sim_bridge.robot.ground_texture import layout_for

    w = env.world
    c, lay = w.client, layout_for(w.scene.road)
    rng = np.random.default_rng(3)
    poses = [
        (
            lay.origin[0] + rng.uniform(-0.6, 0.6) + (lay.size[0] if k % 2 else 0),
            lay.origin[1] + rng.uniform(-0.6, lay.size[1] + 0.6),
            rng.uniform(-3, 3),
        )
        for k in range(24)
    ]
    poses += [
        (
            lay.origin[0] + rng.uniform(0, lay.size[0]),
            lay.origin[1] + rng.uniform(-0.6, 0.6) + (lay.size[1] if k % 2 else 0),
            rng.uniform(-3, 3),
        )
        for k in range(24)
    ]
    xy, hd = w.scene.road.point_at(1.0)
    poses.append((xy[0], xy[1], hd))

    def shots():
        out = []
        for x, y, yaw in poses:
            c.resetBasePositionAndOrientation(w.robot, [x, y, 0.05], c.getQuaternionFromEuler([0, 0, yaw]))
            out.append(w.render())
        return np.stack(out)

    framed = shots()
    c.resetBasePositionAndOrientation(w.robot, [lay.origin[0] - 2.0, 0.0, 0.05], [0, 0, 0, 1])
    ground_rgb = w.render()[32, 32]  # only the frame in view
    in_view = (framed == ground_rgb).all(axis=-1).any(axis=(1, 2))
    assert in_view.sum() >= 10 and not in_view.all()  # the edge is in view in many shots
    with w.full_ground_box():
        full = shots()
    np.testing.assert_array_equal(framed, full)
    env.reset(seed=0)


def test_deferred_camera_renders_the_same_frames(cache):
    """With ``defer_camera`` step/reset skip the camera; camera_observation() renders the
    frame of that state on demand, equal to what a normal step returns, once per step."""
    normal = RoadLoopEnv("E1", grid=GRID, action_mode="continuous")
    lazy = RoadLoopEnv("E1", grid=GRID, action_mode="continuous")
    lazy.defer_camera = True
    try:
        obs_n, info_n = normal.reset(seed=5)
        obs_l, info_l = lazy.reset(seed=5)
        assert obs_l is None and "camera" not in info_l
        calls = []
        render = lazy.world.render
        lazy.world.render = lambda *a, **k: calls.append(1) or render(*a, **k)
        for t in range(30):
            if t % 3 == 0:  # only some frames are looked at
                o, cam = lazy.camera_observation()
                o2, _ = lazy.camera_observation()  # cached: no second render this step
                np.testing.assert_array_equal(o, obs_n)
                np.testing.assert_array_equal(cam, info_n["camera"])
                assert o2 is o
            a = np.array([0.4, 0.5 * np.sin(t / 5)], np.float32)
            obs_n, _, _, _, info_n = normal.step(a)
            obs_l, _, _, _, info_l = lazy.step(a)
            assert obs_l is None
            np.testing.assert_array_equal(info_l["pose"], info_n["pose"])
            np.testing.assert_array_equal(info_l["csi"], info_n["csi"])
        assert len(calls) == 10
    finally:
        normal.close()
        lazy.close()
