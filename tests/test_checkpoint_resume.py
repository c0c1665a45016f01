"""Checkpoints: round trip, refusal of bad files, exact resume, no silent overwrite, NaN stop."""
import csv

import pytest
import torch

from softac.config import ConfigError
from softac.policy import load_learner
from softac.train import train
from softac.train.checkpoint import CheckpointError, load_checkpoint
from softac.train.loop import NonFiniteLoss


def _params(algo):
    return torch.cat([p.detach().flatten() for m in (algo.actor, algo.critic, algo.critic_target) for p in m.parameters()])


def test_round_trip_and_refusals(tmp_path, tiny_cfg):
    cfg = tiny_cfg()
    train(cfg, run_dir=tmp_path / "a")
    _, algo, state = load_learner(tmp_path / "a")
    assert state["step"] == 600
    obs = {"obs": torch.randn(5, 3)}
    _, algo2, _ = load_learner(tmp_path / "a" / "checkpoint.pt")
    assert torch.equal(algo.act(obs, True), algo2.act(obs, True))

    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing")
    raw = (tmp_path / "a" / "checkpoint.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="truncated or not a softac checkpoint") as e:
        load_checkpoint(tmp_path / "cut.pt")
    assert "\n" not in str(e.value)
    for junk in (b"junk\n", b"\x80\x02}q"):  # not a zip: torch reads them as legacy pickles, which fail otherwise
        (tmp_path / "junk.pt").write_bytes(junk)
        with pytest.raises(CheckpointError, match="truncated or not a softac checkpoint"):
            load_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="not a softac checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    # Resuming with a different learning setup is refused.
    with pytest.raises(CheckpointError, match="another config.*algo.batch_size"):
        train(tiny_cfg("algo.batch_size=64"), resume=True, run_dir=tmp_path / "a")


def test_existing_run_is_never_overwritten(tmp_path, tiny_cfg):
    cfg = tiny_cfg("run.total_steps=250")
    train(cfg, run_dir=tmp_path / "r")
    before = (tmp_path / "r" / "checkpoint.pt").read_bytes()
    with pytest.raises(ConfigError, match="already exists; pass --resume.*or --force"):
        train(cfg, run_dir=tmp_path / "r")
    assert (tmp_path / "r" / "checkpoint.pt").read_bytes() == before
    train(cfg, run_dir=tmp_path / "r", force=True)


@pytest.mark.parametrize("beside", [False, True], ids=["sync", "env-beside-update"])
def test_resume_reproduces_the_uninterrupted_run(tmp_path, tiny_cfg, beside):
    # A run killed after its checkpoint at step 300 and resumed must make the same updates
    # (same env states, same random actions, same minibatches) as the run that never stopped;
    # also where the env steps in its own process while the update runs.
    opts = ("buffer.save_with_checkpoint=true", f"env.step_beside_update={str(beside).lower()}")
    full = train(tiny_cfg(*opts), run_dir=tmp_path / "full")
    train(tiny_cfg(*opts, "run.total_steps=300"), run_dir=tmp_path / "half")
    resumed = train(tiny_cfg(*opts, "run.total_steps=600"), resume=True, run_dir=tmp_path / "half")
    _, a, sa = load_learner(tmp_path / "full")
    _, b, sb = load_learner(tmp_path / "half")
    assert sa["step"] == sb["step"] == 600 and sa["updates"] == sb["updates"] == 401  # steps 200..600
    assert torch.equal(_params(a), _params(b))
    assert torch.equal(a.log_alpha, b.log_alpha)
    assert full.final_eval["returns"] == resumed.final_eval["returns"]
    rows = (tmp_path / "half" / "train.csv").read_text().splitlines()
    assert len(rows) == len((tmp_path / "full" / "train.csv").read_text().splitlines())
    # The resumed process's rate counts its own steps over its own time, not over the earlier process's too.
    log = {int(r["step"]): r for r in csv.DictReader(rows)}
    own_time = float(log[400]["time"]) - float(log[300]["time"])  # the checkpoint at 300 comes after its row
    assert float(log[400]["steps_per_s"]) >= 100 / own_time * (1 - 1e-6)


def test_resume_without_the_replay_refills_it_before_updating(tmp_path, tiny_cfg, capsys):
    """Without the replay in the checkpoint the resumed run collects learning_starts steps with its policy before
    it updates again, rather than training on the same few fresh transitions (tiny_cfg: learning_starts 200)."""
    train(tiny_cfg("run.total_steps=300"), run_dir=tmp_path / "r")
    _, _, before = load_learner(tmp_path / "r")
    train(tiny_cfg("run.total_steps=600"), resume=True, run_dir=tmp_path / "r")
    _, _, after = load_learner(tmp_path / "r")
    assert "resumed without the replay buffer" in capsys.readouterr().out
    assert before["updates"] == 101 and after["updates"] == 101 + 101  # steps 200..300, then 500..600
    # Keeping the replay from now on is a change a resumed run may make; its checkpoints then hold the buffer.
    train(tiny_cfg("run.total_steps=900", "buffer.save_with_checkpoint=true"), resume=True, run_dir=tmp_path / "r")
    _, _, kept = load_learner(tmp_path / "r")
    assert kept["buffer"] is not None and kept["updates"] == 202 + 101  # refilled once more: 800..900


def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path, tiny_cfg):
    cfg = tiny_cfg("algo.reward_scale=1e39", "run.checkpoint_every=100", "run.log_every=50")
    with pytest.raises(NonFiniteLoss, match="NaN or inf"):
        train(cfg, run_dir=tmp_path / "nan")
    _, algo, state = load_learner(tmp_path / "nan")
    assert state["step"] == 100 and state["updates"] == 0  # the loss blew up at the first update (step 200)
    assert torch.isfinite(_params(algo)).all()


def test_a_checkpoint_from_before_a_new_setting_still_resumes(tmp_path, tiny_cfg):
    """Settings added later take their defaults (which keep the earlier behaviour) when an older checkpoint
    resumes; a setting that really differs is still refused."""
    from softac.train.checkpoint import save_checkpoint

    train(tiny_cfg("run.total_steps=300"), run_dir=tmp_path / "old")
    path = tmp_path / "old" / "checkpoint.pt"
    state = torch.load(path, weights_only=False)
    for section, key in (("env", "step_beside_update"), ("run", "flush_denormal"), ("algo", "actor_update")):
        del state["config"][section][key]
    state.pop("format", None)
    save_checkpoint(state, path)
    # ... and on another thread count: how fast, not what it learns.
    train(tiny_cfg("run.total_steps=400", "run.threads=2"), resume=True, run_dir=tmp_path / "old")
    assert load_learner(tmp_path / "old")[2]["step"] == 400
    with pytest.raises(CheckpointError, match="another config.*actor_update"):
        train(tiny_cfg("run.total_steps=500", "algo.actor_update=simultaneous"), resume=True, run_dir=tmp_path / "old")


# --------------------------------------------------------------------------- the logs a resume goes on with
def _steps(path):
    return [r["step"] for r in csv.DictReader(open(path))]


@pytest.fixture
def stopped_run(tmp_path, tiny_cfg):
    """A run checkpointed at step 300 (rows every 100 steps, an evaluation every 100), and its logs' bytes."""
    run = tmp_path / "r"
    train(tiny_cfg("run.total_steps=300", "run.eval_every=100"), run_dir=run)
    return run, {n: (run / n).read_bytes() for n in ("train.csv", "eval.csv", "episodes.csv")}


def test_a_row_cut_by_a_kill_is_dropped_before_the_resumed_run_appends(stopped_run, tiny_cfg, capsys):
    run, logs = stopped_run
    # A kill mid-append of the row at step 400 (past the checkpoint) left "4" and no newline.
    with open(run / "train.csv", "ab") as f:
        f.write(b"4")
    train(tiny_cfg("run.total_steps=600", "run.eval_every=100"), resume=True, run_dir=run)
    assert _steps(run / "train.csv") == [str(s) for s in range(100, 700, 100)]  # not 100, 200, 300, 4400, ...
    assert _steps(run / "eval.csv") == [str(s) for s in range(100, 700, 100)]
    assert f"{run / 'train.csv'}: dropped a row cut short at line 5" in capsys.readouterr().out


def test_a_row_written_twice_is_repaired_and_a_missing_one_refused(stopped_run, tiny_cfg, capsys):
    run, logs = stopped_run
    lines = logs["train.csv"].decode().splitlines(keepends=True)
    (run / "train.csv").write_text("".join(lines[:3] + lines[2:]))  # the row at 200 twice
    train(tiny_cfg("run.total_steps=400", "run.eval_every=100"), resume=True, run_dir=run)
    assert _steps(run / "train.csv") == ["100", "200", "300", "400"]
    assert "dropped 1 row written twice" in capsys.readouterr().out
    cfg = tiny_cfg("run.total_steps=500", "run.eval_every=100")
    for name, cut in (("train.csv", 2), ("eval.csv", 1), ("episodes.csv", 1)):
        before = {n: (run / n).read_bytes() for n in logs}
        rows = before[name].decode().splitlines(keepends=True)
        (run / name).write_text("".join(rows[:cut] + rows[cut + 1:]))  # a row lost
        damaged = (run / name).read_bytes()
        with pytest.raises(ValueError, match=f"{run / name} disagrees with the checkpoint of step 400: it holds "
                                             f"{len(rows) - 2} rows up to that step where the run had written "
                                             f"{len(rows) - 1} \\(missing rows\\); nothing was changed") as e:
            train(cfg, resume=True, run_dir=run)
        assert "\n" not in str(e.value)
        assert (run / name).read_bytes() == damaged  # refused: left as found
        (run / name).write_bytes(before[name])
    train(cfg, resume=True, run_dir=run)
    assert _steps(run / "train.csv") == ["100", "200", "300", "400", "500"]


@pytest.mark.parametrize("damage, message", [
    (lambda b: b[:60] + b"\xff\xfe" + b[60:], "train.csv, line 1: not UTF-8 text"),
    (lambda b: b.replace(b"\n200,", b"\ntwo hundred,", 1), "train.csv, line 3: the step 'two hundred' is not a number"),
    (lambda b: b.replace(b"\n200,", b"\n200,1,", 1), "train.csv, line 3: "),
    (lambda b: b"st", "train.csv disagrees with the checkpoint of step 300: it holds 0 rows"),
], ids=["not-utf8", "bad-step", "extra-field", "header-cut"])
def test_a_log_that_does_not_read_is_refused_naming_its_file_and_line(damage, message, stopped_run, tiny_cfg):
    run, logs = stopped_run
    (run / "train.csv").write_bytes(damage(logs["train.csv"]))
    damaged = (run / "train.csv").read_bytes()
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        train(tiny_cfg("run.total_steps=400", "run.eval_every=100"), resume=True, run_dir=run)
    assert (run / "train.csv").read_bytes() == damaged and load_learner(run)[2]["step"] == 300


def test_a_cut_header_of_an_empty_log_starts_it_again(tmp_path):
    from softac.log import repaired_log

    (tmp_path / "eval.csv").write_text("step,ret")
    assert repaired_log(tmp_path / "eval.csv", 100) == ("", f"{tmp_path / 'eval.csv'}: held only a header cut short; "
                                                            f"it starts again")
