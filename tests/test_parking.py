"""highway-env parking-v0 through softac's env factory: leaves, variants as settings, reward, evaluation."""

import numpy as np
import pytest
import torch

from softac.config import ConfigError, EnvConfig, ParkingConfig, load_config
from softac.envs import make_env, make_vector_env
from softac.envs.parking import parking_reward

pytest.importorskip("highway_env")
torch.set_num_threads(1)


def _env(**parking):
    return make_env(EnvConfig(id="parking-v0", parking=ParkingConfig(**parking)))


def test_goal_leaves_are_float32_kinematics():
    env = _env(walls=False)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    for key, leaf in obs.items():
        assert leaf.dtype == np.float32 and leaf.shape == (6,)
        assert env.observation_space[key].contains(leaf)
    # x, y, vx, vy, cos h, sin h: the heading is a unit vector, the car starts at rest
    assert np.isclose(obs["achieved_goal"][4] ** 2 + obs["achieved_goal"][5] ** 2, 1, atol=1e-5)
    assert obs["achieved_goal"][2] == 0 and obs["achieved_goal"][3] == 0
    env.close()


def test_variants_are_settings():
    core = lambda env: env.unwrapped
    walls, open_lot = _env(walls=True), _env(walls=False, parked_vehicles=5)
    walls.reset(seed=0)
    open_lot.reset(seed=0)
    kinds = lambda env: [type(o).__name__ for o in core(env).road.objects]
    assert kinds(walls).count("Obstacle") == 4 and kinds(open_lot).count("Obstacle") == 0
    assert len(core(open_lot).road.vehicles) == 1 + 5
    assert core(open_lot).config["reward_weights"] == [1.0, 0.3, 0.0, 0.0, 0.02, 0.02]
    walls.close()
    open_lot.close()


def test_episode_steps_is_the_time_limit_in_policy_steps():
    env = _env(walls=False, episode_steps=7)
    env.reset(seed=0)
    ends = []
    for t in range(7):
        *_, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        ends.append((terminated, truncated))
    assert ends[-1] == (False, True) and all(e == (False, False) for e in ends[:-1])
    env.close()


def test_reward_is_the_pure_goal_reward_plus_the_collision_penalty():
    env = _env(walls=True, reward_weights=[1.0, 0.5, 0.0, 0.0, 0.1, 0.1], collision_reward=-3.0)
    spec = env.get_wrapper_attr("goal_spec")()
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(0)
    crashed = False
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        a, d = torch.as_tensor(obs["achieved_goal"])[None], torch.as_tensor(obs["desired_goal"])[None]
        want = float(spec.compute_reward(a, d)[0]) + (-3.0 if info["crashed"] else 0.0)
        assert reward == pytest.approx(want, abs=1e-5)
        assert bool(spec.is_success(a, d)[0]) == info["is_success"]
        crashed |= info["crashed"]
        if terminated or truncated:
            assert terminated == (info["crashed"] or info["is_success"])
            obs, _ = env.reset()
    assert crashed  # full throttle at random does hit the walls: the penalty path was checked
    env.close()


def test_pure_reward_matches_highway_env_compute_reward_on_a_batch():
    env = _env(walls=False)
    rng = np.random.default_rng(1)
    a, d = rng.normal(size=(64, 6)), rng.normal(size=(64, 6))
    want = env.unwrapped.compute_reward(a, d, {})
    w = env.unwrapped.config["reward_weights"]
    np.testing.assert_allclose(parking_reward(a, d, w), want, rtol=1e-12)
    got = parking_reward(torch.as_tensor(a), torch.as_tensor(d), w)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-10)
    env.close()


def test_bad_parking_settings_are_one_line_errors():
    with pytest.raises(ConfigError, match="env.parking.parked_vehicles"):
        load_config("pendulum", ["env.id=parking-v0", "env.parking.parked_vehicles=-1"])
    with pytest.raises(ConfigError, match="unknown key 'env.parking.wall'"):
        load_config("pendulum", ["env.id=parking-v0", "env.parking.wall=false"])
    with pytest.raises(ConfigError, match="reward_weights"):
        _env(reward_weights=[1.0, 0.3])
    with pytest.raises(ConfigError, match="parking-v0"):
        make_env(EnvConfig(id="parking-parked-v0"))
    with pytest.raises(ConfigError, match="episode_steps"):
        make_env(EnvConfig(id="parking-v0", max_episode_steps=50))
    with pytest.raises(ConfigError, match="parking-v0 only"):
        make_env(EnvConfig(id="Pendulum-v1", parking=ParkingConfig(walls=False)))


def test_evaluation_reports_success_crash_return_and_length():
    from softac.train.evaluate import evaluate, format_eval

    class FullThrottle:
        def act(self, obs, deterministic=True):
            return torch.tensor([[1.0, 0.3]])

    cfg = EnvConfig(id="parking-v0", parking=ParkingConfig(walls=True, episode_steps=100))
    res = evaluate(FullThrottle(), cfg, episodes=3, seed=0)
    assert set(res) >= {"success_rate", "crash_rate", "return_mean", "length_mean"}
    assert res["crash_rate"] == 1.0 and res["success_rate"] == 0.0  # into the wall every time
    assert res["length_mean"] < 100
    assert "crash rate 100%" in format_eval(res)


def test_parking_runs_in_parallel_async_envs():
    envs = make_vector_env(EnvConfig(id="parking-v0", n_envs=2, parking=ParkingConfig(walls=False, episode_steps=5)))
    try:
        obs, _ = envs.reset(seed=0)
        assert obs["desired_goal"].shape == (2, 6)
        assert not np.allclose(obs["desired_goal"][0], obs["desired_goal"][1])  # seeds differ per env
        for _ in range(5):
            obs, r, term, trunc, info = envs.step(np.zeros((2, 2), np.float32))
        assert trunc.all() and "final_obs" in info
    finally:
        envs.close()


def test_training_videos_record_every_n_episodes_and_compile_labelled(tmp_path):
    import imageio.v2 as imageio

    from softac.envs.parking import POINT_GOAL_ID
    from softac.train.loop import train

    # no updates (learning_starts past the end): 30-step episodes, 12 of them in 360 steps
    cfg = load_config("pendulum", [f"env.id={POINT_GOAL_ID}", "algo.learning_starts=1000", "run.total_steps=360",
                                   "run.video_every=5", "run.eval_every=1000", "run.eval_episodes=1",
                                   "run.progress=false", "run.threads=1"])
    res = train(cfg, run_dir=tmp_path / "run")
    videos = res.run_dir / "videos"
    episodes = sum(1 for _ in open(res.run_dir / "episodes.csv")) - 1
    clips = sorted(videos.glob("episode_*.mp4"))
    assert [int(p.stem.split("_")[1]) for p in clips] == list(range(5, episodes + 1, 5)) and len(clips) >= 2
    compiled = imageio.mimread(videos / "training.mp4", memtest=False)
    per_clip = [imageio.mimread(p, memtest=False) for p in clips]
    assert len(compiled) == sum(len(c) for c in per_clip)
    # the label differs between clips (episode 5 vs episode 10) and is absent from the raw clip frames
    first, second = compiled[0].astype(int), compiled[len(per_clip[0])].astype(int)
    corner = (slice(0, 14), slice(0, 70))
    assert np.abs(first[corner] - second[corner]).mean() > 5
    assert np.abs(first[corner] - per_clip[0][0].astype(int)[corner]).mean() > 20


def test_render_draws_the_lot_without_a_display():
    import softac.video  # noqa: F401  (sets SDL's dummy video driver, under which highway-env stops drawing)

    env = make_env(EnvConfig(id="parking-v0", parking=ParkingConfig(walls=False)), render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(3):
        env.step(np.array([1.0, 0.5], np.float32))
    later = env.render()
    env.close()
    assert first.shape == (300, 600, 3) and first.std() > 20  # lot lines and cars, not a blank frame
    assert np.abs(later.astype(int) - first.astype(int)).mean() > 0.5  # the car moved


@pytest.mark.parametrize("walls,parked", [(False, 0), (True, 5), (True, 20)])
def test_fast_observations_give_highway_envs_own_trajectories(walls, parked):
    """The pandas-free observe (8x faster steps) and the skipped lane search (fast_simulation, ~2x) give
    exactly highway-env's own episodes: observations, rewards, terminations, success and crashes."""
    import gymnasium as gym

    fast = _env(walls=walls, parked_vehicles=parked)
    own = gym.make("parking-v0", config={"add_walls": walls, "vehicles_count": parked, "duration": 1e9})
    rng = np.random.default_rng(0)
    fast.reset(seed=3)
    own.reset(seed=3)
    ends = crashes = 0
    for i in range(250):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        a, ra, ta, _, ia = fast.step(action)
        b, rb, tb, _, ib = own.step(action)
        for key in a:
            assert np.array_equal(a[key], b[key].astype(np.float32)), key
        assert (ra, ta, ia["is_success"], ia["crashed"]) == (rb, tb, bool(ib["is_success"]), ib["crashed"])
        crashes += ia["crashed"]
        if ta or i % 60 == 59:
            ends += 1
            fast.reset(seed=i)
            own.reset(seed=i)
    assert ends >= 4
    assert crashes > 0 or not walls  # collisions with walls / parked cars were exercised
    assert fast.unwrapped.road.vehicles[0].on_state_update.__name__ == "_no_op"
    fast.close()
    own.close()
