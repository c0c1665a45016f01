"""DINO pretraining on the task's frames and the linear probe: numbers a person can recompute, and the CLI."""

import csv
import math

import numpy as np
import pytest
import torch

from softac.cli import main
from softac.pretrain import dino
from softac.pretrain.frames import FrameSet, collect
from softac.probe import ProbeShapeError, linear_probe, r2_score, ridge_predictions

TINY = ["arch=tiny", "batch_size=16", "out_dim=64", "hidden_dim=64", "bottleneck_dim=32", "local_crops_number=2",
        "threads=1", "progress=false", "log_every=1", "freeze_last_layer=0", "warmup_epochs=0", "lr=0.005",
        "momentum_teacher=0.9"]


@pytest.fixture(scope="module")
def frames_file(tmp_path_factory):
    """96 frames of the racing task (4 episodes of 24 steps, scripted driver), cached as pretraining caches them."""
    from softac.pretrain.config import DinoConfig

    path = tmp_path_factory.mktemp("frames") / "frames.npz"
    collect(DinoConfig().env, 96, "scripted", seed=0, episode_steps=24).save(path)
    return path


def _losses(run_dir):
    with open(run_dir / "pretrain.csv", newline="") as f:
        return [float(r["loss"]) for r in csv.DictReader(f)]


# --------------------------------------------------------------------------- the loss, by hand
def _softmax(z):
    e = [math.exp(v - max(z)) for v in z]
    return [v / sum(e) for v in e]


def test_dino_loss_is_cross_entropy_of_centred_sharpened_teacher_over_pairs_of_different_views():
    teacher = [[1.0, 0.0], [0.0, 1.0]]              # 2 global views, batch 1, K = 2
    student = [[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]  # the 2 global views and 1 local view
    center, t_temp, s_temp = [0.5, 0.0], 0.5, 1.0
    p_t = [_softmax([(a - c) / t_temp for a, c in zip(t, center)]) for t in teacher]  # centred, sharpened
    log_p_s = [[math.log(p) for p in _softmax([a / s_temp for a in s])] for s in student]
    pairs = [(0, 1), (0, 2), (1, 0), (1, 2)]        # never a view against itself
    expected = sum(-sum(pt * lp for pt, lp in zip(p_t[i], log_p_s[v])) for i, v in pairs) / len(pairs)
    with_same_view = (expected * 4 - sum(pt * lp for i in (0, 1) for pt, lp in zip(p_t[i], log_p_s[i]))) / 6

    loss = dino.dino_loss(torch.tensor(student)[:, None], torch.tensor(teacher)[:, None], torch.tensor(center),
                          s_temp, t_temp)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert abs(expected - with_same_view) > 1e-3  # the exclusion of same-view pairs is what the number checks
    # Centring: with c = 0 the teacher's first view is sharper toward prototype 0, and the loss differs.
    uncentred = dino.dino_loss(torch.tensor(student)[:, None], torch.tensor(teacher)[:, None], torch.zeros(2),
                               s_temp, t_temp)
    assert abs(uncentred.item() - expected) > 1e-3

    new_center = dino.update_center(torch.tensor(center), torch.tensor(teacher)[:, None], momentum=0.9)
    assert new_center.tolist() == pytest.approx([0.9 * 0.5 + 0.1 * 0.5, 0.9 * 0.0 + 0.1 * 0.5])


def test_teacher_is_the_students_exponential_moving_average():
    torch.manual_seed(0)
    student, teacher = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.detach().clone() for p in teacher.parameters()]
    dino.ema_update(teacher, student, momentum=0.75)
    for t0, t, s in zip(before, teacher.parameters(), student.parameters()):
        assert torch.allclose(t, 0.75 * t0 + 0.25 * s)


def test_cosine_schedules_and_teacher_temperature_warmup():
    values = [dino.cosine_schedule(s, total=10, base=1.0, final=0.0, warmup=2, start=0.0) for s in (0, 1, 2, 6, 10)]
    assert values == pytest.approx([0.0, 0.5, 1.0, 0.5, 0.0])  # linear warm-up, cosine's half way at step 6
    assert dino.cosine_schedule(4, 10, 0.996, 1.0) == pytest.approx(1.0 - 0.004 * (1 + math.cos(math.pi * 0.4)) / 2)
    assert [dino.teacher_temperature(s, 4, 0.04, 0.07) for s in (0, 2, 4, 9)] == pytest.approx([0.04, 0.055, 0.07, 0.07])


def test_multi_crop_gives_two_global_and_n_local_normalised_crops():
    from softac.pretrain.config import load

    cfg = load(None, ["arch=tiny", "local_crops_number=3"])
    sizes = dino.crop_sizes(cfg, 64)
    assert sizes == (64, 32)
    frames = torch.randint(0, 256, (5, 64, 64), dtype=torch.uint8)
    crops = dino.multi_crop(frames, cfg, sizes, torch.Generator().manual_seed(0))
    assert [tuple(c.shape) for c in crops] == [(5, 3, 64, 64)] * 2 + [(5, 3, 32, 32)] * 3
    # A grey frame: the three channels are one grey image standardised with ImageNet's per-channel mean and std.
    grey = crops[0][:, 0] * 0.229 + 0.485
    assert torch.allclose(crops[0][:, 2] * 0.225 + 0.406, grey, atol=1e-5)
    assert grey.min() >= -1e-5 and grey.max() <= 1 + 1e-5
    # Same generator state, same crops: what an exact resume relies on.
    again = dino.multi_crop(frames, cfg, sizes, torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b) for a, b in zip(crops, again))


# --------------------------------------------------------------------------- pretraining through the CLI
def test_pretraining_lowers_the_loss_and_writes_weights_the_vit_loader_reads(frames_file, tmp_path, capsys):
    from softac.nets.vit import FrozenViT

    out = tmp_path / "dino"
    # DINO's own head and temperature, under which the student's first steps fit the teacher quickly (the
    # recipe's sharper teacher takes longer: the test above).
    quick = ["use_bn_in_head=false", "teacher_temp=0.04", "warmup_teacher_temp=0.04"]
    assert main(["pretrain", "dino", *TINY, *quick, "epochs=1", f"out_dir={out}", f"data.cache={frames_file}"]) == 0
    losses = _losses(out)
    assert len(losses) == 6  # 96 frames / 16 per step
    # Over a few steps the student fits the teacher's (centred, sharpened) targets before the centre catches up.
    assert max(losses[-2:]) < 0.5 * losses[0]
    assert "env.racing.vit_path=" in capsys.readouterr().out

    loaded = FrozenViT.build(str(out / "vit"), "tiny", quiet=True)
    random_init = FrozenViT.build(None, "tiny", quiet=True)
    frames = torch.as_tensor(FrameSet.load(frames_file).frames[:4])
    assert loaded.pretrained and loaded.backbone.config.image_size == 64
    assert not torch.allclose(loaded(frames), random_init(frames), atol=1e-4)  # the weights moved
    teacher = torch.load(out / "checkpoint.pt", weights_only=True)["teacher"]
    cls = teacher["backbone.embeddings.cls_token"]
    assert torch.equal(loaded.backbone.embeddings.cls_token.float(), cls)  # the teacher's backbone is what is kept


def _rows(run_dir):
    with open(run_dir / "pretrain.csv", newline="") as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def test_default_recipe_keeps_the_teacher_away_from_both_collapses(frames_file, tmp_path):
    # 60 steps on 96 frames, the tiny ViT and a 64-prototype head, the recipe's defaults otherwise. A uniform
    # teacher has entropy log 64 = 4.16 per frame; a teacher with every frame on one prototype has the entropy of
    # the batch's mean distribution at 0. Without batch norm in the head the same run goes through the second
    # collapse into the first (the trials on the racing frames did so with DINO's ImageNet settings).
    small = ["arch=tiny", "batch_size=16", "out_dim=64", "hidden_dim=64", "bottleneck_dim=32", "threads=1",
             "progress=false", "log_every=1", "epochs=10", f"data.cache={frames_file}"]
    log_k = math.log(64)
    assert main(["pretrain", "dino", *small, f"out_dir={tmp_path / 'recipe'}"]) == 0
    last = _rows(tmp_path / "recipe")[-6:]
    assert max(r["teacher_entropy"] for r in last) < log_k - 2.0  # each frame's target is sharp, not uniform
    assert min(r["batch_entropy"] for r in last) > 2.0  # and the batch spreads over e^2 = 7+ prototypes
    for r in last:
        assert r["kl"] == pytest.approx(r["loss"] - r["teacher_entropy"], abs=1e-5)

    assert main(["pretrain", "dino", *small, "use_bn_in_head=false", f"out_dir={tmp_path / 'no-bn'}"]) == 0
    rows = _rows(tmp_path / "no-bn")
    assert rows[0]["batch_entropy"] < 1.0  # first every frame on (nearly) one prototype
    assert min(r["teacher_entropy"] for r in rows[-6:]) > log_k - 0.5  # then uniform


def test_resumed_pretraining_gives_the_same_losses(frames_file, tmp_path, capsys):
    args = [*TINY, "epochs=2", f"data.cache={frames_file}"]
    assert main(["pretrain", "dino", *args, f"out_dir={tmp_path / 'straight'}"]) == 0
    assert main(["pretrain", "dino", *args, f"out_dir={tmp_path / 'resumed'}", "--until", "5"]) == 0
    assert len(_losses(tmp_path / "resumed")) == 5
    assert main(["pretrain", "dino", "--resume", str(tmp_path / "resumed")]) == 0
    straight, resumed = _losses(tmp_path / "straight"), _losses(tmp_path / "resumed")
    assert len(straight) == 12 and resumed == straight
    capsys.readouterr()
    assert main(["pretrain", "dino", "--resume", str(tmp_path / "resumed"), "lr=0.1"]) == 2
    assert "lr would change what the run learns" in capsys.readouterr().err
    assert main(["pretrain", "dino", *args, f"out_dir={tmp_path / 'straight'}"]) == 2  # no silent overwrite
    assert "--resume to go on with it, --force" in capsys.readouterr().err


def test_force_clears_neither_a_training_run_nor_a_run_in_use(frames_file, tmp_path, capsys):
    from softac import config as C
    from softac.store import RunLock

    run = tmp_path / "sac"  # what `softac train` leaves: its own config.yaml and checkpoint.pt
    run.mkdir()
    C.save_yaml(C.Config(), run / "config.yaml")
    (run / "checkpoint.pt").write_bytes(b"the run's weights")
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    assert main(["pretrain", "dino", *TINY, "epochs=1", f"out_dir={run}", f"data.cache={frames_file}", "--force"]) == 2
    assert "is not a `softac pretrain dino` run" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before

    import yaml

    from softac.pretrain.config import DinoConfig, to_dict

    dino_run = tmp_path / "dino"  # a pretraining's files, while another process still trains in it
    dino_run.mkdir()
    (dino_run / "config.yaml").write_text(yaml.safe_dump(to_dict(DinoConfig())))
    (dino_run / "checkpoint.pt").write_bytes(b"its weights")
    lock = RunLock(dino_run)
    try:
        assert main(["pretrain", "dino", *TINY, "epochs=1", f"out_dir={dino_run}", f"data.cache={frames_file}",
                     "--force"]) == 2
        assert "is in use by" in capsys.readouterr().err
        assert (tmp_path / "dino" / "checkpoint.pt").exists()
    finally:
        lock.release()
    (tmp_path / "file").write_text("")
    assert main(["pretrain", "dino", *TINY, f"out_dir={tmp_path / 'file'}"]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err


def test_a_refused_pretraining_leaves_no_run_in_the_way_of_the_next(frames_file, tmp_path, capsys):
    out = tmp_path / "dino"
    # 96 frames: a batch of 128 cannot be drawn, and the refusal writes no config.yaml that would block a retry.
    assert main(["pretrain", "dino", *TINY, "batch_size=128", f"out_dir={out}", f"data.cache={frames_file}"]) == 2
    assert "batch_size: 128 is more than the" in capsys.readouterr().err
    assert not (out / "config.yaml").exists()
    assert main(["pretrain", "dino", *TINY, "epochs=1", "--until", "1", f"out_dir={out}",
                 f"data.cache={frames_file}"]) == 0, capsys.readouterr().err


def test_bad_pretraining_settings_are_one_line(capsys):
    for bad, said in ((["arch=vit-huge"], "arch: 'vit-huge' is not valid"),
                      (["global_crops_scale=[0.9,0.2]"], "low <= high"),
                      (["data.source=replay"], "data.replay: data.source is replay")):
        assert main(["pretrain", "dino", *bad]) == 2
        err = capsys.readouterr().err
        assert said in err and err.count("\n") == 1


# --------------------------------------------------------------------------- the probe
def test_probe_recovers_a_known_linear_map_and_not_noise():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(600, 20))
    A = rng.normal(size=(20, 2))
    Y = np.column_stack([X @ A + 3.0, rng.normal(size=(600, 1))])  # two linear targets, one of pure noise
    res = linear_probe(X[:400], Y[:400], X[400:], Y[400:], groups=np.arange(400) // 50)
    assert res.r2[0] > 0.999 and res.r2[1] > 0.999
    assert res.r2[2] < 0.05  # noise is not predictable
    assert r2_score(Y[:, :1], np.full((600, 1), Y[:, 0].mean()))[0] == pytest.approx(0.0, abs=1e-12)


def test_ridge_closed_form_in_primal_and_dual_agrees_with_the_normal_equations():
    rng = np.random.default_rng(1)
    for n, d in ((50, 8), (12, 30)):  # D <= N (primal) and D > N (dual)
        X, Y, Xn = rng.normal(size=(n, d)), rng.normal(size=(n, 2)), rng.normal(size=(5, d))
        Xc, Yc = X - X.mean(0), Y - Y.mean(0)
        w = np.linalg.solve(Xc.T @ Xc + 0.3 * np.eye(d), Xc.T @ Yc)
        expected = (Xn - X.mean(0)) @ w + Y.mean(0)
        assert np.allclose(ridge_predictions(X, Y, Xn, (0.3,))[0], expected, atol=1e-8)


def test_probe_refuses_mismatched_shapes_in_one_line(capsys):
    X, Y = np.zeros((10, 4)), np.zeros((9, 2))
    with pytest.raises(ProbeShapeError) as e:
        linear_probe(X, Y, X, np.zeros((10, 2)))
    assert "one row per frame" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ProbeShapeError, match="same columns"):
        linear_probe(X, np.zeros((10, 2)), np.zeros((3, 5)), np.zeros((3, 2)))
    assert main(["probe"]) == 2
    assert "name at least one encoder" in capsys.readouterr().err


def test_probe_refuses_its_arguments_before_collecting_frames(tmp_path, monkeypatch, capsys):
    import softac.pretrain.frames as frames

    monkeypatch.setattr(frames, "collect", lambda *a, **k: pytest.fail("frames collected for a refused command"))
    assert main(["probe", "--vit", "random", "--data", str(tmp_path / "no" / "frames.npz")]) == 2
    assert "there is no folder" in capsys.readouterr().err
    for held_out in ("0", "1", "1.5"):  # every episode held out would leave nothing to fit
        with pytest.raises(SystemExit):
            main(["probe", "--vit", "random", "--held-out", held_out])
        assert "--held-out: expected a fraction strictly between 0 and 1" in capsys.readouterr().err


def test_probe_and_attention_maps_of_a_vit_through_the_cli(frames_file, tmp_path, capsys):
    assert main(["probe", "--vit", "random", "--arch", "tiny", "--data", str(frames_file), "--held-out", "0.5",
                 "--out", str(tmp_path / "probe.md")]) == 0
    text = (tmp_path / "probe.md").read_text()
    assert "| ViT random init (tiny) | 640 (tokens of 4 frames) |" in text and "R^2 lateral_offset" in text
    assert main(["inspect", "--vit", "random", "--arch", "tiny", "--data", str(frames_file), "--frames", "2",
                 "--out", str(tmp_path / "att")]) == 0
    assert sorted(p.name for p in (tmp_path / "att").iterdir()) == ["attention0000.png", "attention0001.png"]
    from softac.nets.vit import FrozenViT

    vit = FrozenViT.build(None, "tiny", quiet=True)
    frames = torch.as_tensor(FrameSet.load(frames_file).frames[:3])
    heads = vit.attention(frames, heads=True)
    assert heads.shape == (3, 2, 4, 4) and torch.allclose(heads.mean(1), vit.attention(frames))


def test_a_runs_replay_gives_its_frames_in_order_and_the_probe_reads_them(tmp_path, capsys):
    """from_replay: every frame the run's frame buffer holds, in the order written, each episode one chain of prev
    links, each observed frame with the car state its transition saw; the probe fits on them (--replay)."""
    from softac.pretrain.frames import from_replay

    run = tmp_path / "run"
    assert main(["train", "racing-asymmetric", "--run-dir", str(run), "env.racing.size=40", "run.total_steps=120",
                 "algo.learning_starts=200", "algo.hidden_sizes=[16]", "algo.cnn_channels=[4,8,8]",
                 "algo.encoder_features=8", "run.eval_every=1000", "run.eval_episodes=1", "run.progress=false",
                 "env.racing.max_frames=80", "buffer.save_with_checkpoint=true"]) == 0, capsys.readouterr().err
    fs = from_replay(run)
    buf = torch.load(run / "checkpoint.pt", weights_only=True)["buffer"]
    assert len(fs) == buf["frames_written"] and fs.frames.shape[1:] == (40, 40)
    ep = fs.episodes()
    starts = np.flatnonzero(fs.prev == np.arange(len(fs)))
    assert len(starts) == 3 and np.all(np.diff(ep) >= 0)  # 120 steps of 40: three episodes, one after another
    assert np.all(fs.prev[1:] <= np.arange(1, len(fs)))
    # The stack of transition t as the buffer rebuilds it, and its state, are the frame set's at obs_frame[t].
    t = 70
    j = int(np.flatnonzero(np.all(fs.frames == buf["frames"]["image"][buf["obs_frame"][t]].numpy(), axis=(1, 2)))[0])
    assert np.allclose(fs.state[j], buf["obs"]["state"][t].numpy())
    last = fs.last_episodes(2)
    assert len(last) == int(np.sum(ep >= 1)) and np.array_equal(last.frames, fs.frames[ep >= 1])
    assert np.all(last.prev <= np.arange(len(last))) and len(np.flatnonzero(last.prev == np.arange(len(last)))) == 2
    assert main(["probe", "--replay", str(run), "--run", str(run), "--episodes", "3", "--held-out", "0.34"]) == 0
    out = capsys.readouterr().out
    assert f"| run {run} | 8 (CNN over 4 frames) |" in out and f"frames: replay of {run / 'checkpoint.pt'}" in out
    assert main(["probe", "--run", str(run), "--episodes", "2"]) == 2
    assert "--episodes N picks the last episodes of --replay" in capsys.readouterr().err
