"""SAC learns: Pendulum-v1 with a fixed seed reaches a deterministic eval return >= -250 within 15k steps."""

from softac.config import load_config
from softac.train import train


def test_sac_learns_pendulum(tmp_path):
    # Seed 1 evaluates at -176 by 4k steps and -168 at 8k (10 episodes; untrained is about -1,300).
    cfg = load_config("pendulum", ["run.seed=1", "run.total_steps=8000", "run.eval_every=4000",
                                   "run.eval_episodes=10", "run.progress=false", "run.threads=1"])
    res = train(cfg, run_dir=tmp_path / "pendulum")
    assert res.final_eval["return_mean"] >= -250, res.final_eval
