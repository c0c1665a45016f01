"""SAC learns: Pendulum-v1 with a fixed seed reaches a deterministic eval return >= -250 within 15k steps."""

from softac.config import load_config
from softac.train import train


def test_sac_learns_pendulum(tmp_path):
    cfg = load_config("pendulum", ["run.seed=1", "run.total_steps=15000", "run.eval_every=5000",
                                   "run.eval_episodes=10", "run.progress=false", "run.threads=1"])
    res = train(cfg, run_dir=tmp_path / "pendulum")
    assert res.final_eval["return_mean"] >= -250, res.final_eval
