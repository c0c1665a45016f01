"""What the finite-weights check costs at a checkpoint: the bipedal-walker-sac SAC ([256, 256], Adam state after real
updates), the check (one inf-norm per tensor and one host sync) against the checkpoint write it guards.

    .venv/bin/python bench/finite_check.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import torch


def main() -> None:
    from softac.config import load_config
    from softac.log import RunLogger
    from softac.train.checkpoint import save_checkpoint
    from softac.train.loop import Trainer, _floats, first_non_finite, prepare_run_dir

    torch.set_num_threads(1)
    cfg = load_config("bipedal-walker-sac", ["run.total_steps=600", "algo.learning_starts=500", "run.progress=false",
                                         "run.eval_every=100000000", "run.checkpoint_every=100000000",
                                         "buffer.save_with_checkpoint=false", "algo.compile=off"])
    with tempfile.TemporaryDirectory() as d:
        run_dir = Path(d) / "run"
        lock = prepare_run_dir(run_dir, False, False)
        trainer, log = Trainer(cfg, run_dir), RunLogger(run_dir, tensorboard=False)
        try:
            trainer.run(log)  # 100 updates: the optimisers' moments exist
            state = trainer.state_dict()
            n = sum(v.numel() for _, v in _floats(state["algo"]) if isinstance(v, torch.Tensor))

            def best_of(fn, repeats: int) -> float:
                times = []
                for _ in range(repeats):
                    t0 = time.perf_counter()
                    fn()
                    times.append(time.perf_counter() - t0)
                return min(times)

            assert first_non_finite(state["algo"]) is None
            check = best_of(lambda: first_non_finite(state["algo"]), 50)
            state_dict = best_of(trainer.state_dict, 50)
            write = best_of(lambda: save_checkpoint(trainer.state_dict(), run_dir / "checkpoint.pt"), 10)
        finally:
            trainer.close()
            log.close()
            lock.release()
    print(f"bipedal-walker-sac state: {n:,} floats (weights, targets, Adam moments)")
    print(f"finite check {check * 1e3:.2f} ms (the state_dict it reads: {state_dict * 1e3:.2f} ms); "
          f"checkpoint write {write * 1e3:.1f} ms; the check is {check / write:.1%} of the write")


if __name__ == "__main__":
    main()
