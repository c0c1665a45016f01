"""softac/Biped3D-v0: report 001's 3D biped on MuJoCo, its T(x, a, b), leaves, nine reward terms and logs."""

import csv
import math
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import yaml

from softac.cli import main
from softac.config import ConfigError, load_config
from softac.envs import make_env
from softac.envs.biped3d import JOINTS, STANDING_HEIGHT, TERMS, Biped3DEnv, T, T_inverse

W = {"progress": 10.0, "speed": 0.1, "fall": -20.0, "fallen": -0.1, "get_up_try": 5.0, "get_up": 5.0,
     "feet_contact": 0.05, "approach": 10.0, "reach": 100.0}  # Biped3DConfig's default weights, by hand


def biped(**kwargs) -> Biped3DEnv:
    env = Biped3DEnv(**kwargs)
    env.reset(seed=0)
    return env


def hold(env) -> np.ndarray:
    """The action that keeps every servo at its current angle (T^-1 of the joint positions)."""
    return T_inverse(env.data.qpos[env._qpos_index], env._low, env._high)


def lie(env) -> None:
    """Lay the robot face down on the floor: its pelvis 0.12 m high, below fall_height (0.55)."""
    env.data.qpos[2] = 0.12
    env.data.qpos[3:7] = [math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0]  # 90 degrees about y


def test_T_maps_minus_one_and_one_to_each_limit():
    assert T(-1.0, -30.0, 30.0) == -30.0 and T(1.0, -30.0, 30.0) == 30.0 and T(0.0, -30.0, 30.0) == 0.0
    assert T(0.5, 0.0, 140.0) == 105.0  # (140 - 0)(0.5 + 1)/2 + 0
    assert T(-0.5, -100.0, 30.0) == -67.5  # (30 + 100)(0.5)/2 - 100
    assert T_inverse(105.0, 0.0, 140.0) == 0.5
    env = biped()
    for x in (-1.0, 1.0):
        env.step(np.full(10, x))
        np.testing.assert_allclose(env.data.ctrl, env._high if x > 0 else env._low)
    env.step(np.full(10, 7.0))  # outside [-1, 1]: clipped to the limits, never past them
    np.testing.assert_allclose(env.data.ctrl, env._high)


def test_model_has_the_ten_joints_limits_and_masses_it_declares():
    env = biped()
    m = env.model
    hinges = [m.joint(i) for i in range(m.njnt) if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    assert [j.name for j in hinges] == [name for name, _, _ in JOINTS]
    np.testing.assert_allclose(np.degrees([j.range for j in hinges]), [(lo, hi) for _, lo, hi in JOINTS], atol=1e-9)
    # One position servo per joint, its control range the joint's range (what T maps onto).
    assert m.nu == 10 and all(m.actuator(i).trntype == mujoco.mjtTrn.mjTRN_JOINT for i in range(m.nu))
    np.testing.assert_allclose(m.actuator_ctrlrange, [j.range for j in hinges])
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert m.body_mass.sum() == pytest.approx(27.0)
    # The flag is seen, never touched.
    flag = m.body("flag").id
    flag_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == flag]
    assert flag_geoms and all(m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0 for g in flag_geoms)


def test_observation_leaves_standing_at_reset():
    env = Biped3DEnv(flag_distance=(5.0, 10.0), flag_bearing=90.0)
    obs, info = env.reset(seed=3)
    assert {k: v.shape for k, v in obs.items()} == {
        "joint_pos": (10,), "joint_vel": (10,), "orientation": (3,), "height": (1,), "linear_velocity": (3,),
        "angular_velocity": (3,), "flag": (3,), "foot_contact": (2,)}
    assert obs in env.observation_space
    np.testing.assert_allclose(obs["orientation"], [0, 0, 1], atol=1e-6)  # upright: up is the pelvis's z
    assert obs["height"][0] == pytest.approx(STANDING_HEIGHT, abs=0.01)
    np.testing.assert_allclose(obs["joint_pos"], T_inverse(env.data.qpos[7:17], env._low, env._high), rtol=1e-6)
    distance, sin_b, cos_b = obs["flag"]
    flag = env.data.mocap_pos[0]
    assert distance == pytest.approx(math.hypot(*flag[:2]), rel=1e-6) and 5.0 <= distance <= 10.0
    assert math.atan2(sin_b, cos_b) == pytest.approx(math.atan2(flag[1], flag[0]), abs=1e-5)  # heading is +x
    assert abs(math.atan2(sin_b, cos_b)) <= math.pi / 2
    for _ in range(20):
        obs, *_ = env.step(hold(env))
    np.testing.assert_array_equal(obs["foot_contact"], [1, 1])  # standing on both soles


def test_flag_never_spawns_inside_the_robot():
    env = Biped3DEnv(flag_distance=(1.0, 2.0), flag_bearing=180.0)
    for seed in range(50):
        env.reset(seed=seed)
        flag = env.data.mocap_pos[0, :2]
        # Every part of the robot is within 0.25 m of the pelvis's vertical: a flag 1 m out is clear of it.
        parts = env.data.xpos[1:env.model.body("flag").id, :2]
        assert np.linalg.norm(parts - env.data.qpos[:2], axis=1).max() < 0.25
        assert np.linalg.norm(flag - env.data.qpos[:2]) >= 1.0


def test_fall_fallen_get_up_terms_on_hand_made_heights():
    env = biped()
    f = lambda **k: env.step_features(**{"travelled": 0.2, "forward_speed": 2.0, "contacts": 0.5, "approach": 0.1,
                                         "reached": False, "height_before": 0.9, **k})
    up = f(height=0.9, was_fallen=False, fallen=False)
    assert up == {"progress": 0.2, "speed": 1.0, "fall": 0.0, "fallen": 0.0, "get_up_try": 0.0, "get_up": 0.0,
                  "feet_contact": 0.5, "approach": 0.1, "reach": 0.0}  # speed 2 m/s over 1 m/s, clipped to 1
    fell = f(height=0.3, was_fallen=False, fallen=True)
    assert (fell["fall"], fell["fallen"], fell["progress"], fell["speed"], fell["feet_contact"]) == (1, 1, 0, 0, 0)
    assert f(height=0.4, was_fallen=True, fallen=True)["get_up_try"] == pytest.approx(0.1)  # 0.4 - 0.3
    assert f(height=0.35, was_fallen=True, fallen=True)["get_up_try"] == 0.0  # below the best since the fall
    assert f(height=0.5, was_fallen=True, fallen=True)["get_up_try"] == pytest.approx(0.1)  # 0.5 - 0.4
    still = f(height=0.5, was_fallen=True, fallen=True)
    assert (still["fall"], still["fallen"], still["get_up_try"]) == (0.0, 1.0, 0.0)
    rose = f(height=0.8, was_fallen=True, fallen=False)
    assert (rose["get_up"], rose["fallen"], rose["get_up_try"]) == (1.0, 0.0, 0.0)


def test_pelvis_on_the_ground_gives_the_fall_then_the_fallen_penalty_and_ends_only_when_set():
    for terminate in (False, True):
        env = biped(terminate_on_fall=terminate)
        lie(env)
        _, reward, terminated, _, info = env.step(hold(env))
        t = info["reward_terms"]
        assert t["fall"] == W["fall"] and t["fallen"] == W["fallen"] and t["progress"] == 0 and t["speed"] == 0
        assert info["fallen"] and terminated is terminate
        if not terminate:
            _, _, terminated, _, info = env.step(hold(env))
            assert info["reward_terms"]["fall"] == 0.0 and info["reward_terms"]["fallen"] == W["fallen"]
            assert not terminated


def test_step_terms_against_the_state_they_come_from():
    env = biped()
    obs = None
    for _ in range(30):
        x0 = env.data.qpos[:2].copy()
        rot = env._rotation().copy()
        before = env._distance
        obs, reward, _, _, info = env.step(hold(env))
        t = info["reward_terms"]
        forward = rot[:2, 0] / np.linalg.norm(rot[:2, 0])
        assert t["progress"] == pytest.approx(W["progress"] * (env.data.qpos[:2] - x0) @ forward)
        assert t["approach"] == pytest.approx(W["approach"] * (before - obs["flag"][0]), abs=1e-5)
        assert t["feet_contact"] == pytest.approx(W["feet_contact"] * obs["foot_contact"].mean())
        assert sum(t.values()) == pytest.approx(reward, abs=1e-12)
        assert list(t) == list(TERMS)


@pytest.mark.parametrize("after_reach", ["move", "end"])
def test_reaching_the_flag_rewards_once_then_moves_it_or_ends(after_reach):
    env = biped(after_reach=after_reach, flag_distance=(5.0, 6.0))
    env.data.mocap_pos[0, :2] = env.data.qpos[:2] + [0.2, 0.0]
    env._distance = 0.2
    obs, _, terminated, _, info = env.step(hold(env))
    assert info["reward_terms"]["reach"] == W["reach"] and info["flags_reached"] == 1 and info["is_success"]
    assert terminated is (after_reach == "end")
    if after_reach == "move":
        assert 5.0 <= obs["flag"][0] <= 6.0 + 0.05  # a new flag 5-6 m from the pelvis
        _, _, _, _, info = env.step(hold(env))
        assert info["reward_terms"]["reach"] == 0.0 and info["flags_reached"] == 1
        assert abs(info["reward_terms"]["approach"]) < 1.0  # measured to the new flag, not the old one


def test_terms_sum_to_the_reward_and_over_the_episode_through_make_env():
    cfg = load_config("biped3d", ["env.biped3d.episode_steps=60", "env.biped3d.terminate_on_fall=false"]).env
    env = make_env(cfg)
    obs, _ = env.reset(seed=1)
    rng = np.random.default_rng(0)
    ret, sums, done = 0.0, dict.fromkeys(TERMS, 0.0), False
    while not done:
        obs, r, terminated, truncated, info = env.step(rng.uniform(-1, 1, 10).astype(np.float32))
        assert sum(info["reward_terms"].values()) == pytest.approx(r, abs=1e-12)
        ret += r
        for k, v in info["reward_terms"].items():
            sums[k] += v
        done = terminated or truncated
    assert truncated and not terminated  # the time limit of env.biped3d.episode_steps, no fall ending
    assert info["episode_reward_terms"] == pytest.approx(sums)
    assert sum(info["episode_reward_terms"].values()) == pytest.approx(ret)


def test_passes_gymnasiums_check_env():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded velocity leaves: a warning, not a failure
        check_env(gym.make("softac/Biped3D-v0").unwrapped, skip_render_check=True)


def test_bad_options_are_one_line_errors():
    for overrides, said in ((["env.biped3d.flag_distance=[6,5]"], "flag_distance"),
                            (["env.max_episode_steps=10"], "episode_steps"),
                            (["env.kwargs={frame_skip: 2}"], "env.biped3d")):
        with pytest.raises(ConfigError, match=said):
            make_env(load_config("biped3d", overrides).env)
    with pytest.raises(ConfigError, match="applies to"):
        make_env(load_config("pendulum", ["env.biped3d.frame_skip=2"]).env)


def test_a_missing_opengl_backend_is_said_in_one_line(monkeypatch):
    def no_gl(*args, **kwargs):
        raise RuntimeError("an OpenGL platform library has not been loaded into this process")

    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    env = Biped3DEnv(render_mode="rgb_array")
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="MUJOCO_GL=egl .*MUJOCO_GL=osmesa") as e:
        env.render()
    assert "\n" not in str(e.value)


def test_train_logs_each_term_per_episode_and_plots_them(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    run = tmp_path / "run"
    # Fixed 50-step episodes (no fall ending them), so the episode count and the per-row means are known.
    tiny = ["env.biped3d.episode_steps=50", "env.biped3d.terminate_on_fall=false", "algo.hidden_sizes=[16,16]",
            "algo.batch_size=16", "algo.learning_starts=150", "run.total_steps=200", "run.eval_every=200",
            "run.eval_episodes=1", "run.log_every=100", "run.checkpoint_every=100", "run.progress=false",
            "buffer.capacity=1000"]
    assert main(["train", "biped3d", *tiny, "--run-dir", str(run)]) == 0, capsys.readouterr().err
    # Tables and plots that read runs without torch find the terms in the run's spec.
    assert yaml.safe_load((run / "env_spec.yaml").read_text())["reward_terms"] == list(TERMS)
    with open(run / "episodes.csv") as f:
        episodes = list(csv.DictReader(f))
    assert len(episodes) == 4
    for e in episodes:
        assert sum(float(e[f"term_{k}"]) for k in TERMS) == pytest.approx(float(e["return"]), abs=1e-6)
    with open(run / "train.csv") as f:
        rows = list(csv.DictReader(f))
    # Each row: the mean over the episodes since the last row (two 50-step episodes per 100 steps).
    first = np.mean([float(e["term_fallen"]) for e in episodes[:2]])
    assert float(rows[0]["episode_term_fallen"]) == pytest.approx(first)
    assert main(["train", "--resume", str(run), "run.total_steps=250"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert main(["plot", "--terms", str(run)]) == 0, capsys.readouterr().err
    assert f"wrote {run / 'terms.png'}" in capsys.readouterr().out and (run / "terms.png").stat().st_size > 10_000
    assert main(["plot", "--terms", str(run), str(run)]) == 2
    assert "--terms draws one run's policy" in capsys.readouterr().err
