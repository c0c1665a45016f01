"""``softac probe``: how much of the privileged car state a frozen encoder's features hold, measured before any RL.

A linear probe: ridge regression, in closed form, from an encoder's features of the agent's frame stacks to the
car state the critic reads (by default speed, heading error and the offset from the centre line), fitted on some
episodes and scored on held-out ones (other tracks) by R^2 per target,
``R^2 = 1 - sum (y - y_hat)^2 / sum (y - mean y)^2`` (the mean is the held-out frames'). The ridge penalty is chosen
among ``lambdas`` by grouped cross-validation over the fitting episodes (whole episodes per fold, because
neighbouring frames are near copies and would reward too little penalty).

Encoders: a ViT (a pretrained directory or weights file, e.g. ``softac pretrain dino``'s ``vit``, or ``random`` for
the random-init backbone the agent falls back to; a pretraining's ``vit_init`` is its own backbone before training,
the control for a shape no ``--arch`` names, such as ``patch_size=8``), its tokens taken as the agent takes them
(``vit_block``, ``vit_pool``) for every frame of the stack; and the actor's trained image encoder of a run (its CNN,
or its head over frozen ViT tokens).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from softac.config import ConfigError
from softac.pretrain.frames import FrameSet

TARGETS = ("speed", "heading_error", "lateral_offset")
LAMBDAS = tuple(10.0 ** k for k in range(-2, 7))  # on standardised features: from almost none to almost all
BATCH = 256  # frames per encoder forward


class ProbeShapeError(ConfigError):
    """Features and targets that do not fit together, worded as one line."""


# --------------------------------------------------------------------------- ridge regression
def _check(X_train, Y_train, X_test, Y_test) -> None:
    shapes = (f"features {tuple(X_train.shape)} / {tuple(X_test.shape)}, "
              f"targets {tuple(Y_train.shape)} / {tuple(Y_test.shape)}")
    if any(a.ndim != 2 for a in (X_train, Y_train, X_test, Y_test)):
        raise ProbeShapeError(f"probe: expected 2-d [rows, columns] arrays, got {shapes} (fit / held out)")
    if len(X_train) != len(Y_train) or len(X_test) != len(Y_test):
        raise ProbeShapeError(f"probe: features and targets need one row per frame, got {shapes} (fit / held out)")
    if X_train.shape[1] != X_test.shape[1] or Y_train.shape[1] != Y_test.shape[1]:
        raise ProbeShapeError(f"probe: the fitted and held-out frames need the same columns, got {shapes}")
    if len(X_train) < 2 or len(X_test) < 1:
        raise ProbeShapeError(f"probe: needs at least 2 fitted and 1 held-out frame, got {shapes}")


def ridge_predictions(X: np.ndarray, Y: np.ndarray, X_new: np.ndarray, lambdas) -> np.ndarray:
    """``[len(lambdas), len(X_new), T]``: ridge regression of ``Y`` ``[N, T]`` on ``X`` ``[N, D]`` with an intercept,
    ``w = argmin |Y - b - X w|^2 + lambda |w|^2`` (the intercept unpenalised), applied to ``X_new``.

    Closed form through the eigen-decomposition of the smaller Gram matrix: with centred ``X = U S V^T``,
    ``w = V diag(s / (s^2 + lambda)) U^T Y`` (primal ``X^T X`` when D <= N, dual ``X X^T`` otherwise)."""
    X, Y, X_new = (np.asarray(a, np.float64) for a in (X, Y, X_new))
    mx, my = X.mean(0), Y.mean(0)
    Xc, Yc, Xn = X - mx, Y - my, X_new - mx
    out = []
    if X.shape[1] <= X.shape[0]:
        s2, V = np.linalg.eigh(Xc.T @ Xc)  # X^T X = V S^2 V^T
        XtY = V.T @ (Xc.T @ Yc)
        XnV = Xn @ V
        for lam in lambdas:
            out.append(XnV @ (XtY / (np.clip(s2, 0, None) + lam)[:, None]))
    else:
        s2, U = np.linalg.eigh(Xc @ Xc.T)  # X X^T = U S^2 U^T; w = X^T U (S^2 + lambda)^-1 U^T Y
        UtY = U.T @ Yc
        KnU = (Xn @ Xc.T) @ U
        for lam in lambdas:
            out.append(KnU @ (UtY / (np.clip(s2, 0, None) + lam)[:, None]))
    return np.stack(out) + my


def r2_score(Y: np.ndarray, Y_hat: np.ndarray) -> np.ndarray:
    """R^2 per column: ``1 - SS_res / SS_tot`` around the column's own mean (nan for a constant column)."""
    Y, Y_hat = np.asarray(Y, np.float64), np.asarray(Y_hat, np.float64)
    ss_res = ((Y - Y_hat) ** 2).sum(0)
    ss_tot = ((Y - Y.mean(0)) ** 2).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.nan)


def standardise(X_train: np.ndarray, X_test: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Columns scaled by the fitted frames' mean and std, so one penalty grid suits every encoder."""
    mean, std = X_train.mean(0), X_train.std(0)
    std = np.where(std > 1e-8, std, 1.0)
    return (X_train - mean) / std, (X_test - mean) / std


@dataclass
class ProbeResult:
    r2: np.ndarray        # [T] on the held-out frames
    lam: float            # the penalty cross-validation chose
    dims: int


def linear_probe(X_train, Y_train, X_test, Y_test, lambdas=LAMBDAS, groups=None, folds: int = 5) -> ProbeResult:
    """Ridge probe: the penalty chosen by (grouped) k-fold cross-validation on the fitted frames, then the
    fit on all of them scored by R^2 on the held-out ones. ``groups`` (e.g. episodes): rows that share a fold."""
    X_train, Y_train, X_test, Y_test = (np.asarray(a, np.float64) for a in (X_train, Y_train, X_test, Y_test))
    _check(X_train, Y_train, X_test, Y_test)
    lambdas = tuple(lambdas)
    X_train, X_test = standardise(X_train, X_test)
    if len(lambdas) > 1:
        groups = np.arange(len(X_train)) if groups is None else np.asarray(groups)
        uniq = np.unique(groups)
        k = min(folds, len(uniq))
        if k < 2:
            raise ProbeShapeError("probe: choosing the penalty needs at least 2 groups (episodes) of fitted frames")
        fold_of = {g: i % k for i, g in enumerate(uniq)}
        fold = np.array([fold_of[g] for g in groups])
        sse = np.zeros(len(lambdas))
        for f in range(k):
            tr, va = fold != f, fold == f
            pred = ridge_predictions(X_train[tr], Y_train[tr], X_train[va], lambdas)
            # Squared errors in units of each target's spread, so no target dominates the choice.
            sse += (((pred - Y_train[va]) / (Y_train.std(0) + 1e-12)) ** 2).sum((1, 2))
        lam = lambdas[int(np.argmin(sse))]
    else:
        lam = lambdas[0]
    pred = ridge_predictions(X_train, Y_train, X_test, (lam,))[0]
    return ProbeResult(r2_score(Y_test, pred), lam, X_train.shape[1])


# --------------------------------------------------------------------------- encoders' features
def _batched(fn, n: int) -> np.ndarray:
    parts = [fn(slice(i, min(i + BATCH, n))) for i in range(0, n, BATCH)]
    return np.concatenate(parts)


def stacked(per_frame: np.ndarray, fs: FrameSet, idx: np.ndarray, stack: int) -> np.ndarray:
    """``[len(idx), stack * F]``: the per-frame features of each stack's frames (oldest first), as the agent's
    features leaf lays them out."""
    out, j = [], np.asarray(idx, np.int64)
    for _ in range(stack):
        out.append(per_frame[j])
        j = fs.prev[j]
    return np.concatenate(out[::-1], axis=1)


def vit_features(path: str | None, fs: FrameSet, idx: np.ndarray, stack: int, arch: str = "dino-vits16",
                 block: int = -1, pool: int = 2, image_size: int | None = None) -> np.ndarray:
    """A frozen ViT's tokens (CLS and pooled patches, standardised, as ``env.racing.features: vit`` stores them)
    of every frame of the stacks ending at ``idx``: ``[len(idx), stack * (1 + pool^2) * D]``."""
    from softac.nets.vit import FrozenViT

    vit = FrozenViT.build(path, arch, block, pool, image_size, quiet=True).eval()
    frames = torch.as_tensor(fs.frames)
    per_frame = _batched(lambda s: vit(frames[s]).flatten(1).numpy(), len(fs))
    return stacked(per_frame, fs, idx, stack)


def run_features(run: str | Path, fs: FrameSet, idx: np.ndarray) -> tuple[np.ndarray, str]:
    """The actor's trained image encoders of a run (its CNN over the frame stack, or its head over the stacked
    frozen ViT tokens), concatenated: ``([len(idx), F], what)``."""
    from softac.envs.tasks import frame_size, frozen_features
    from softac.nets.encoders import Detached
    from softac.policy import actor_encoder, load_learner, run_spec

    cfg, algo, state = load_learner(run)
    space = run_spec(state, cfg).observation_space
    enc = actor_encoder(algo.actor)
    leaves = dict(getattr(enc, "leaf", {}))
    if not leaves:
        raise ConfigError(f"--run {run}: its actor reads no image or ViT features through an encoder of its own "
                          f"(it reads {', '.join(getattr(enc, 'keys', ()) or ('vectors',))}); nothing to probe")
    parts, what = [], []
    for key, module in leaves.items():
        module = module.module if isinstance(module, Detached) else module
        module.eval()
        if key == "image":
            stack, h, w = space[key].shape
            if fs.frames.shape[1:] != (h, w):
                size_key = (frame_size(cfg.env) or (None, "env's frame size"))[1]
                raise ConfigError(f"--run {run}: its actor reads {h}x{w} frames, the probe's are "
                                  f"{fs.frames.shape[1]}x{fs.frames.shape[2]}; probe it on frames of its task "
                                  f"(--data collected with its {size_key})")
            stacks = lambda s: torch.as_tensor(fs.stacks(idx[s], stack))
            with torch.no_grad():
                parts.append(_batched(lambda s: module(stacks(s)).float().numpy(), len(idx)))
            what.append(f"CNN over {stack} frames")
        elif key == "features":
            vit = frozen_features(cfg.env)
            frames = torch.as_tensor(fs.frames)
            tokens = _batched(lambda s: vit(frames[s]).numpy(), len(fs))  # [N, T, D]
            stack = space[key].shape[0]
            j, seq = np.asarray(idx, np.int64), []
            for _ in range(stack):
                seq.append(tokens[j])
                j = fs.prev[j]
            leaf = torch.as_tensor(np.stack(seq[::-1], axis=1))  # [n, S, T, D]
            with torch.no_grad():
                parts.append(_batched(lambda s: module(leaf[s]).float().numpy(), len(idx)))
            what.append("head over frozen ViT tokens")
    return np.concatenate(parts, axis=1), ", ".join(what)


# --------------------------------------------------------------------------- the command
def targets_of(fs: FrameSet, targets) -> np.ndarray:
    missing = [t for t in targets if t not in fs.state_names]
    if missing:
        raise ConfigError(f"--targets: {', '.join(missing)} not in the frames' state; valid: "
                          f"{', '.join(fs.state_names) or '(the frames hold no state)'}")
    return fs.state[:, [fs.state_names.index(t) for t in targets]]


def probe(fs: FrameSet, encoders: list[tuple[str, object]], targets=TARGETS, held_out: float = 0.25, seed: int = 0,
          stack: int = 4, lambdas=LAMBDAS, vit_options: dict | None = None) -> list[dict]:
    """One row per encoder: its name, feature size, chosen penalty and held-out R^2 per target.

    ``encoders``: ``("vit", path or None)`` for a frozen ViT (None: random init), ``("run", run_dir)`` for a run's
    actor encoder."""
    from softac.pretrain.frames import split_episodes

    Y = targets_of(fs, targets)
    known = np.flatnonzero(np.isfinite(Y).all(1))
    train, test = split_episodes(fs, held_out, seed)
    train, test = np.intersect1d(train, known), np.intersect1d(test, known)
    groups = fs.episodes()[train]
    vit_options = vit_options or {}
    rows = []
    for kind, what in encoders:
        idx = np.concatenate([train, test])
        if kind == "vit":
            X = vit_features(what, fs, idx, stack, **vit_options)
            name = f"ViT {what}" if what else f"ViT random init ({vit_options.get('arch', 'dino-vits16')})"
            detail = f"tokens of {stack} frames"
        else:
            X, detail = run_features(what, fs, idx)
            name = f"run {what}"
        res = linear_probe(X[:len(train)], Y[train], X[len(train):], Y[test], lambdas, groups)
        rows.append({"encoder": name, "features": f"{res.dims} ({detail})", "lambda": res.lam,
                     **{t: float(r) for t, r in zip(targets, res.r2)}})
    return rows


def table(rows: list[dict], targets, n_fit: int, n_test: int, source: str = "") -> str:
    head = "| encoder | features | ridge lambda | " + " | ".join(f"R^2 {t}" for t in targets) + " |"
    lines = [head, "|" + "---|" * (3 + len(targets))]
    for r in rows:
        cells = " | ".join("nan" if math.isnan(r[t]) else f"{r[t]:.3f}" for t in targets)
        lines.append(f"| {r['encoder']} | {r['features']} | {r['lambda']:g} | {cells} |")
    return "\n".join(lines) + f"\n\nLinear probe (ridge, closed form) fitted on {n_fit} frames, R^2 on {n_test} " \
                              f"held-out frames of other episodes (tracks)" \
                              f"{'; frames: ' + source if source else ''}.\n"
