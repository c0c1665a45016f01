"""The racing env: frames show the track where it is, CarRacing-v3's physics and score, the endings."""

import math

import gymnasium as gym
import numpy as np
import pytest
from matplotlib.path import Path as Polygon

import softac  # noqa: F401  (registers softac/Racing-v0)
from softac.envs.racing import ROAD, STATE_NAMES, RacingEnv


def _on_polygons(env: RacingEnv, n: int, road: bool) -> np.ndarray:
    """Which pixels of the agent's view lie on road tiles (or on curbs), by point-in-polygon in world coordinates."""
    right, forward = env._grid[n]
    x, y = env.car.hull.position
    a = env.car.hull.angle
    pts = np.stack([x + right * math.cos(a) - forward * math.sin(a), y + right * math.sin(a) + forward * math.cos(a)], 1)
    on = np.zeros(len(pts), bool)
    for poly, color in env.road_poly:
        if isinstance(color, np.ndarray) == road:  # road tiles carry numpy colours, curbs tuples
            on |= Polygon(poly).contains_points(pts)
    return on.reshape(n, n)


def test_leaves_and_the_pixel_under_the_car_is_road_at_reset():
    env = gym.make("softac/Racing-v0")
    obs, _ = env.reset(seed=3)
    assert obs["image"].shape == (4, 64, 64) and obs["image"].dtype == np.uint8
    assert obs["state"].shape == (len(STATE_NAMES),) and obs["state"].dtype == np.float32
    assert all(np.array_equal(obs["image"][0], f) for f in obs["image"])  # reset pads with the first frame
    core = env.unwrapped
    frame = obs["image"][-1]
    # The car sits at 3/4 height, centred; the pixel just ahead of its nose and those beside it are road.
    row, col = int(0.75 * 64), 32
    car = np.zeros(64 * 64, bool)
    car[core._car_px[64][0]] = True
    car = car.reshape(64, 64)
    assert car[row, col]
    ahead = row - 1
    while car[ahead, col]:
        ahead -= 1
    assert frame[ahead, col] == ROAD and frame[row, col - 5] == ROAD and frame[row, col + 5] == ROAD
    speed, _, heading, offset, progress, *_ = obs["state"]
    assert abs(speed) < 1e-3 and abs(heading) < 0.02 and abs(offset) < 0.01 and progress < 0.02
    env.close()


def test_frame_shows_road_exactly_where_the_track_is_while_driving():
    env = RacingEnv(size=48)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    checked, seen_road, seen_off = 0, 0, 0
    for t in range(120):
        obs, *_ = env.step(np.array([rng.uniform(-0.3, 0.3), 0.6, 0.0]))
        if t % 30 == 29:
            frame = obs["image"][-1]
            car = np.zeros(48 * 48, bool)
            car[env._car_px[48][0]] = True
            road, curb = _on_polygons(env, 48, True), _on_polygons(env, 48, False)
            keep = ~car.reshape(48, 48) & ~curb
            # Nearest-neighbour sampling can put an edge pixel on either side: allow a thin boundary.
            agree = ((frame == ROAD) == road)[keep].mean()
            assert agree > 0.97, agree
            seen_road, seen_off = seen_road + road[keep].sum(), seen_off + (~road[keep]).sum()
            checked += 1
    assert checked == 4 and seen_road > 200 and seen_off > 200


def test_same_physics_and_score_as_carracing_v3():
    ours = RacingEnv()
    peer = gym.make("CarRacing-v3").unwrapped
    ours.reset(seed=7)
    peer.reset(seed=7)
    rng = np.random.default_rng(1)
    total = 0.0
    for _ in range(150):
        a = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.3, 1.0), 0.0], np.float32)
        _, _, _, _, info = ours.step(a)
        _, r, term, trunc, _ = peer.step(a)
        total += r
        assert not term
    assert np.allclose(ours.car.hull.position, peer.car.hull.position)
    assert info["tiles"] == peer.tile_visited_count > 5
    assert info["carracing_score"] == pytest.approx(total)


def test_reward_counts_tiles_and_penalties():
    env = RacingEnv(time_penalty=0.1, offroad_penalty=2.0)
    env.reset(seed=1)
    tiles_before = env.tile_visited_count  # the tile under the car at reset is not a step's reward
    for _ in range(60):
        _, r, *_, info = env.step(np.array([0.0, 0.8, 0.0]))
        new = info["tiles"] - tiles_before
        tiles_before = info["tiles"]
        assert r == pytest.approx(new - 0.1 - (2.0 if info["offroad"] else 0.0))
    assert tiles_before > 3


def test_endings_offroad_no_progress_and_frames():
    env = RacingEnv(offroad_limit=5)
    env.reset(seed=2)
    for t in range(400):  # full throttle, hard right: off the road soon
        _, _, terminated, truncated, info = env.step(np.array([1.0, 1.0, 0.0]))
        if terminated or truncated:
            break
    assert terminated and not info["is_success"] and env._offroad == 5

    env = RacingEnv(no_progress_limit=10)
    env.reset(seed=2)
    ends = [env.step(np.zeros(3))[2:4] for _ in range(10)]
    assert ends[-1] == (True, False) and not any(any(e) for e in ends[:-1])  # a stall is a failure, as in tmrl

    env = RacingEnv(max_frames=12, action_repeat=4)
    env.reset(seed=2)
    assert [env.step(np.array([0.0, 0.5, 0.0]))[3] for _ in range(3)] == [False, False, True]


def test_action_repeat_is_the_same_physics():
    a, b = RacingEnv(action_repeat=3), RacingEnv()
    a.reset(seed=4)
    b.reset(seed=4)
    for k in range(10):
        act = np.array([0.2 * math.sin(k), 0.7, 0.0])
        a.step(act)
        for _ in range(3):
            b.step(act)
    assert np.allclose(a.car.hull.position, b.car.hull.position)


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match="size must be an integer"):
        RacingEnv(size=2)
    with pytest.raises(ValueError, match="rules must be"):
        RacingEnv(rules="f1")
    env = RacingEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="3 finite numbers"):
        env.step(np.array([np.nan, 0, 0]))


def test_evaluation_reports_the_carracing_score_of_its_episodes():
    import torch

    from softac.config import EnvConfig, RacingConfig
    from softac.envs import make_env
    from softac.train.evaluate import evaluate

    class Throttle:  # straight ahead at half throttle: some tiles, then the no-progress or frame limit
        def act(self, obs, deterministic=True):
            return torch.tensor([[0.0, 0.5, 0.0]]).expand(len(next(iter(obs.values()))), 3)

    cfg = EnvConfig(id="softac/Racing-v0", racing=RacingConfig(max_frames=120, size=32))
    res = evaluate(Throttle(), cfg, episodes=2, seed=3)
    want = []
    for seed in (3, 4):
        env = make_env(cfg)
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(np.array([0.0, 0.5, 0.0]))
            done = terminated or truncated
        want.append(info["carracing_score"])
    assert res["carracing_score"] == pytest.approx(np.mean(want)) and max(want) > 0
