"""run.device: a device torch cannot use here stops `softac train` with one line, before any run directory."""

import pytest
import torch

from softac.cli import main
from softac.config import ConfigError
from softac.device import check_device, valid_devices


def test_an_unusable_device_is_one_line_and_leaves_no_run_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    valid = ", ".join(valid_devices())
    beyond = f"cuda:{torch.cuda.device_count()}"  # one past the last GPU, or any GPU on a CPU build
    for device in (beyond, "gpu", "meta", "cpu:1"):
        assert main(["train", "pendulum", f"run.device={device}", "run.total_steps=10"]) == 2, device
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err
        assert err.startswith(f"error: run.device='{device}': ") and err.endswith(f"; valid here: {valid}\n")
    assert list(tmp_path.iterdir()) == []  # not even runs/


def test_force_with_an_unusable_device_keeps_the_old_run(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "eval.csv").write_text("step,return_mean\n")
    assert main(["train", "pendulum", "run.device=gpu", "--force", "--run-dir", str(run)]) == 2
    assert "an NVIDIA GPU is cuda" in capsys.readouterr().err
    assert (run / "eval.csv").exists()


@pytest.fixture
def two_gpus(monkeypatch):
    """torch as a CUDA build on a machine with two visible GPUs."""
    monkeypatch.setattr(torch.version, "cuda", "12.4")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)


def test_the_gpus_there_are_are_valid_and_named(two_gpus):
    for device in ("cpu", "cuda", "cuda:0", "cuda:1"):
        check_device(device)
    assert valid_devices()[:4] == ["cpu", "cuda", "cuda:0", "cuda:1"]
    with pytest.raises(ConfigError) as e:
        check_device("cuda:3")
    assert str(e.value).startswith("run.device='cuda:3': there are 2 CUDA GPUs here (cuda:0 to cuda:1); "
                                   "valid here: cpu, cuda, cuda:0, cuda:1")


def test_why_cuda_is_not_available(monkeypatch):
    monkeypatch.setattr(torch.version, "cuda", None)
    monkeypatch.setattr(torch.version, "hip", None)
    with pytest.raises(ConfigError, match=r"this torch build \(.*\) has no CUDA support"):
        check_device("cuda")
    monkeypatch.setattr(torch.version, "cuda", "12.4")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="no CUDA GPU is visible to torch"):
        check_device("cuda:0")


@pytest.mark.skipif(torch.backends.mps.is_available(), reason="this machine has an Apple GPU")
def test_mps_without_an_apple_gpu():
    with pytest.raises(ConfigError, match=r"run.device='mps': (this torch build .* has no MPS|MPS is not available)"):
        check_device("mps")
