"""``softac pretrain dino``: a DINO run directory, trained, checkpointed and resumed exactly.

OUT_DIR holds ``config.yaml``, ``checkpoint.pt`` (student, teacher, heads, optimiser, centre, crop generator, log
rows), ``pretrain.csv`` (per logged step: the loss, the teacher's entropy per frame and of the batch's mean, the KL
between teacher and student, the schedules), the frames (``frames.npz`` unless ``data.cache`` names another file),
``vit/``: the teacher's backbone as a Hugging Face model directory (``config.json`` and ``model.safetensors``), which
``env.racing.vit_path`` loads as it loads the published DINO weights, and ``vit_init/``: the same backbone before
the first step, the random-init control of the same shape for ``softac probe --vit OUT_DIR/vit_init --vit
OUT_DIR/vit``.

Every step's randomness comes from the run's own generators (the frame order of epoch e from ``(seed, e)``, the
crops from one generator whose state the checkpoint keeps), so ``--resume`` gives the losses the uninterrupted run
gives, on the same number of threads.
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from softac.config import ConfigError
from softac.log import CSVLog
from softac.pretrain import dino
from softac.pretrain.config import RESUMABLE, DinoConfig, from_dict, to_dict
from softac.pretrain.frames import FrameSet, load_or_collect
from softac.store import (MARKER, TMP, RunLock, atomic_write, check_not_in_use, mark_run_dir, name_problem,
                          run_marker)
from softac.train.loop import Interrupted

CHECKPOINT = "checkpoint.pt"
LOG = "pretrain.csv"
WEIGHTS = "vit"
INITIAL_WEIGHTS = "vit_init"  # the backbone before any step: the random-init control of the same shape
FORMAT = 1
SIGNATURE = ("config.yaml", CHECKPOINT, LOG)
KIND = "pretrain-dino"  # the kind of run its .softac-run names


class NonFinitePretrainLoss(ValueError):
    """The DINO loss became NaN or inf; nothing of that step is saved."""


class PretrainInterrupted(Interrupted):
    resume = "softac pretrain dino --resume"


@dataclass
class PretrainResult:
    run_dir: Path
    step: int
    total_steps: int
    first_loss: float
    last_loss: float
    images_per_second: float
    weights: Path


def _device(cfg: DinoConfig) -> torch.device:
    from softac.device import check_device

    try:
        check_device(cfg.device)
    except ConfigError as e:
        raise ConfigError(str(e).replace("run.device=", "device=", 1)) from None
    return torch.device(cfg.device)


def bf16(cfg: DinoConfig, device: torch.device) -> bool:
    from softac.fast import resolve_precision

    return resolve_precision("dino", cfg.precision, device) == "bf16"


def saved_config(run_dir: Path) -> DinoConfig:
    try:
        data = yaml.safe_load((run_dir / "config.yaml").read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{run_dir / 'config.yaml'}: cannot be read ({type(e).__name__}); is {run_dir} a "
                          f"`softac pretrain dino` run?") from None
    return from_dict(data or {})


def resumed_config(run_dir: Path, overrides) -> DinoConfig:
    """The run's own config with ``overrides`` of the keys a resumed run may change; any other change refused."""
    from softac.config import apply_overrides, flatten

    saved = saved_config(run_dir)
    cfg = from_dict(apply_overrides(to_dict(saved), list(overrides)))
    changed = sorted(k for k, v in flatten(to_dict(cfg)).items() if flatten(to_dict(saved)).get(k) != v
                     and k not in RESUMABLE and k != "out_dir")
    if changed:
        raise ConfigError(f"--resume {run_dir}: {', '.join(changed)} would change what the run learns; a resumed "
                          f"run may change only {', '.join(sorted(RESUMABLE))} (start a new run for the rest)")
    return cfg


class DinoPretraining:
    """One DINO run: frames, student and teacher, optimiser, schedules, logs."""

    def __init__(self, cfg: DinoConfig, run_dir: Path, frames: FrameSet):
        self.cfg, self.run_dir, self.data = cfg, run_dir, frames
        self.device = _device(cfg)
        self.bf16 = bf16(cfg, self.device)
        n = len(frames)
        if n < cfg.batch_size:
            raise ConfigError(f"batch_size: {cfg.batch_size} is more than the {n} frames; valid: at most {n} "
                              f"(or collect more: data.frames)")
        self.steps_per_epoch = n // cfg.batch_size  # DINO drops the last, incomplete batch of an epoch
        self.total_steps = cfg.epochs * self.steps_per_epoch
        self.sizes = dino.crop_sizes(cfg, frames.frames.shape[-1])
        self.student, self.teacher = dino.build_models(cfg, self.sizes[0])
        self.student.to(self.device)
        self.teacher.to(self.device)
        self.optimizer = torch.optim.AdamW(dino.param_groups(self.student), lr=0.0, weight_decay=cfg.weight_decay)
        self.center = torch.zeros(cfg.out_dim, device=self.device)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.frames = torch.as_tensor(frames.frames)
        self.step, self.elapsed, self.rows = 0, 0.0, []
        self._order: tuple[int, torch.Tensor] | None = None

    # ------------------------------------------------------------------ schedules
    def schedules(self, step: int) -> dict:
        cfg, spe = self.cfg, self.steps_per_epoch
        peak = cfg.lr * cfg.batch_size / 256  # DINO's linear scaling rule
        return {
            "lr": dino.cosine_schedule(step, self.total_steps, peak, cfg.min_lr, cfg.warmup_epochs * spe),
            "weight_decay": dino.cosine_schedule(step, self.total_steps, cfg.weight_decay, cfg.weight_decay_end),
            "momentum": dino.cosine_schedule(step, self.total_steps, cfg.momentum_teacher, 1.0),
            "teacher_temp": dino.teacher_temperature(step, cfg.warmup_teacher_temp_epochs * spe,
                                                     cfg.warmup_teacher_temp, cfg.teacher_temp),
        }

    def batch(self, step: int) -> torch.Tensor:
        epoch, i = divmod(step, self.steps_per_epoch)
        if self._order is None or self._order[0] != epoch:
            g = torch.Generator().manual_seed(self.cfg.seed * 1_000_003 + epoch)
            self._order = (epoch, torch.randperm(len(self.frames), generator=g))
        b = self.cfg.batch_size
        return self.frames[self._order[1][i * b:(i + 1) * b]]

    # ------------------------------------------------------------------ one step
    def train_step(self) -> dict:
        cfg, step = self.cfg, self.step
        s = self.schedules(step)
        for i, group in enumerate(self.optimizer.param_groups):
            group["lr"] = s["lr"]
            if i == 0:
                group["weight_decay"] = s["weight_decay"]
        crops = [c.to(self.device) for c in dino.multi_crop(self.batch(step), cfg, self.sizes, self.generator)]
        b, views = crops[0].shape[0], len(crops)
        globals_, locals_ = torch.cat(crops[:2]), crops[2:]
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            with torch.no_grad():
                teacher_out = self.teacher([globals_])
            student_out = self.student([globals_] + ([torch.cat(locals_)] if locals_ else []))
        teacher_out = teacher_out.float().view(2, b, -1)
        loss = dino.dino_loss(student_out.float().view(views, b, -1), teacher_out, self.center, cfg.student_temp,
                              s["teacher_temp"])
        if not torch.isfinite(loss):
            raise NonFinitePretrainLoss(f"the DINO loss is {loss.item()} at step {step}; the last checkpoint is kept "
                                        f"(lower lr, or raise warmup_epochs or teacher_temp's warm-up)")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.clip_grad:
            dino.clip_gradients(self.student, cfg.clip_grad)
        if step < cfg.freeze_last_layer * self.steps_per_epoch:
            for p in self.student.head.last_layer.parameters():
                p.grad = None  # DINO keeps the prototypes fixed while the rest settles
        self.optimizer.step()
        dino.ema_update(self.teacher, self.student, s["momentum"])
        with torch.no_grad():
            # The two collapses of DINO (fig. 7): a uniform teacher has H(P_t) = log K per frame; every frame on one
            # prototype has the batch's mean distribution's entropy H(mean P_t) at 0 (exp of it: the prototypes in
            # use). Learning keeps the first well under log K and the second well above 0. loss = H(P_t) + KL.
            p_t = torch.softmax((teacher_out - self.center) / s["teacher_temp"], dim=-1)
            entropy = -(p_t * torch.log(p_t.clamp(min=1e-12))).sum(-1).mean().item()
            mean_p = p_t.mean(dim=(0, 1))
            batch_entropy = -(mean_p * torch.log(mean_p.clamp(min=1e-12))).sum().item()
        self.center = dino.update_center(self.center, teacher_out, cfg.center_momentum)
        self.step += 1
        return {"loss": loss.item(), "teacher_entropy": entropy, "batch_entropy": batch_entropy,
                "kl": loss.item() - entropy, **s}

    # ------------------------------------------------------------------ files
    def state_dict(self) -> dict:
        return {"format": FORMAT, "config": to_dict(self.cfg), "step": self.step, "elapsed": self.elapsed,
                "student": self.student.state_dict(), "teacher": self.teacher.state_dict(),
                "optimizer": self.optimizer.state_dict(), "center": self.center.cpu(),
                "generator": self.generator.get_state(), "rows": self.rows, "frames": len(self.frames)}

    def load_state_dict(self, state: dict) -> None:
        if state.get("format") != FORMAT or state.get("frames") != len(self.frames):
            raise ConfigError(f"{self.run_dir / CHECKPOINT} was written for {state.get('frames')} frames, the run's "
                              f"frames file holds {len(self.frames)}: the frames changed since (data.cache)")
        self.student.load_state_dict(state["student"])
        self.teacher.load_state_dict(state["teacher"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.center = state["center"].to(self.device)
        self.generator.set_state(state["generator"])
        self.step, self.elapsed, self.rows = state["step"], state["elapsed"], list(state["rows"])

    def save(self) -> None:
        state = self.state_dict()
        atomic_write(self.run_dir / CHECKPOINT, lambda f: torch.save(state, f))
        self.save_weights()

    def save_weights(self, name: str = WEIGHTS) -> Path:
        """The teacher's backbone (DINO's kept network) as a Hugging Face model directory, file by file atomically."""
        out = self.run_dir / name
        out.mkdir(exist_ok=True)
        backbone = copy_fp32(self.teacher.backbone)
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()  # one progress bar per checkpoint, on top of the run's own
        with tempfile.TemporaryDirectory(dir=self.run_dir) as tmp:
            backbone.save_pretrained(tmp)
            for f in sorted(Path(tmp).iterdir()):
                atomic_write(out / f.name, f.read_bytes())
        return out


def copy_fp32(module: torch.nn.Module) -> torch.nn.Module:
    import copy

    return copy.deepcopy(module).float().cpu()


def _is_pretraining(run_dir: Path) -> bool:
    """Whether ``run_dir``'s config.yaml is a pretraining's: a training run holds config.yaml and checkpoint.pt
    too, and --force must never clear one."""
    try:
        saved_config(run_dir)
    except ConfigError:
        return False
    return True


def _prepare(run_dir: Path, resume: bool, force: bool) -> None:
    too_long = name_problem(run_dir)
    if too_long:
        raise ConfigError(f"out_dir {run_dir}: {too_long}; give a shorter out_dir")
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"out_dir {run_dir} is a file, not a directory; give another out_dir")
    # Before anything is read or removed: --force on a run another process is training would clear it under it.
    check_not_in_use(run_dir)
    has = [f for f in SIGNATURE if (run_dir / f).exists()]
    if resume:
        if not (run_dir / CHECKPOINT).exists():
            raise ConfigError(f"--resume {run_dir}: no {CHECKPOINT} there to go on from")
        return
    if run_dir.exists() and any(p.name not in (".lock", "frames.npz") for p in run_dir.iterdir()):
        marker = run_marker(run_dir)
        # A pretraining from before the identity file: its config and its checkpoint (a config.yaml alone may be
        # the user's own, the file the command was given).
        ours = (marker or {}).get("kind") == KIND if marker else (has and _is_pretraining(run_dir)
                                                                  and (run_dir / CHECKPOINT).is_file())
        if not ours:
            raise ConfigError(f"{run_dir} exists and is not a `softac pretrain dino` run (it holds no {MARKER} of "
                              f"one); nothing in it was changed: give another out_dir")
        if not force:
            raise ConfigError(f"{run_dir} holds a pretraining already: --resume to go on with it, --force to start "
                              f"it again, or another out_dir")
        own = (*SIGNATURE, WEIGHTS, INITIAL_WEIGHTS, "frames.npz", MARKER)
        other = sorted(p.name for p in run_dir.iterdir()
                       if p.name != ".lock" and p.name not in own and p.name.removesuffix(TMP) not in own)
        if other:
            raise ConfigError(f"--force: {run_dir} holds {', '.join(other[:5])}, which softac did not write there, so "
                              f"nothing in it was deleted (--force removes only a pretraining's own files); move "
                              f"them out or give another out_dir")
        for name in (*SIGNATURE, WEIGHTS, INITIAL_WEIGHTS, "frames.npz", *(n + TMP for n in SIGNATURE)):
            p = run_dir / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()


def pretrain_dino(cfg: DinoConfig, resume: bool = False, force: bool = False, until: int | None = None,
                  run_dir: str | Path | None = None) -> PretrainResult:
    """Train (or with ``resume`` go on with) the DINO run in ``cfg.out_dir`` (or ``run_dir``); ``until``: stop
    after that many steps in all, checkpointed, to go on later with ``resume``."""
    from softac.train.loop import _StopSignals

    run_dir = Path(run_dir or cfg.out_dir)
    _device(cfg)  # before any directory is made
    _prepare(run_dir, resume, force)
    try:
        lock = RunLock(run_dir)
    except OSError as e:
        raise ConfigError(f"cannot make out_dir {run_dir}: {e.strerror or e}; give an out_dir you can write") from None
    try:
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        cache = Path(cfg.data.cache) if cfg.data.cache else run_dir / "frames.npz"
        frames = load_or_collect(cfg.data, cfg.env, cache, cfg.progress)
        run = DinoPretraining(cfg, run_dir, frames)
        # Only a pretraining that could be built is a run (config.yaml): a refused one leaves at most its frames
        # cache, which the next attempt in this out_dir reads instead of collecting again.
        mark_run_dir(run_dir, KIND, fresh=force and not resume)
        atomic_write(run_dir / "config.yaml", yaml.safe_dump(to_dict(cfg), sort_keys=False))
        log = CSVLog(run_dir / LOG)
        if resume:
            run.load_state_dict(torch.load(run_dir / CHECKPOINT, map_location="cpu", weights_only=True))
            log.truncate_after(run.step)
        elif not (run_dir / INITIAL_WEIGHTS / "config.json").exists():
            run.save_weights(INITIAL_WEIGHTS)
        end = run.total_steps if until is None else min(until, run.total_steps)
        stop = _StopSignals()
        stop.install()
        bar = Bar(end, run.step, cfg.progress)
        images, busy = 0, 0.0
        try:
            while run.step < end:
                t0 = time.perf_counter()
                metrics = run.train_step()
                dt = time.perf_counter() - t0
                run.elapsed += dt
                busy, images = busy + dt, images + cfg.batch_size
                row = {"step": run.step, "epoch": run.step / run.steps_per_epoch, **metrics,
                       "images_per_s": images / busy, "elapsed_s": run.elapsed}
                run.rows.append(row)
                bar.update(run.step, metrics["loss"], images / busy)
                if run.step % cfg.log_every == 0 or run.step == end:
                    log.write(row)
                if stop.signum is not None or run.step % cfg.checkpoint_every == 0 or run.step == end:
                    with stop.deferred():
                        run.save()
                if stop.signum is not None:
                    raise PretrainInterrupted(stop.signum, run.step, run_dir)
        finally:
            bar.close()
            stop.uninstall()
        if run.step == run.total_steps and not (run_dir / WEIGHTS / "config.json").exists():
            run.save()
        losses = [r["loss"] for r in run.rows]
        return PretrainResult(run_dir, run.step, run.total_steps, losses[0] if losses else math.nan,
                              losses[-1] if losses else math.nan, images / busy if busy else math.nan,
                              run_dir / WEIGHTS)
    finally:
        lock.release()


class Bar:
    """A rich progress bar of steps with the loss and images/s."""

    def __init__(self, total: int, start: int, enabled: bool):
        self.bar, self.total = None, total
        if enabled and total > start:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("[bold]dino"), BarColumn(), MofNCompleteColumn(),
                                TextColumn("loss {task.fields[loss]}"), TextColumn("{task.fields[rate]} img/s"),
                                TextColumn("ETA"), TimeRemainingColumn(), console=_console())
            self.bar.start()
            self.task = self.bar.add_task("dino", total=total, completed=start, loss="-", rate="-")
        self._last = 0.0

    def update(self, step: int, loss: float, rate: float) -> None:
        if self.bar is None:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and step < self.total:
            return
        self._last = now
        self.bar.update(self.task, completed=step, loss=f"{loss:.4f}", rate=f"{rate:.1f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _console():
    from rich.console import Console

    return Console(file=sys.stderr)
