"""Interval estimates over runs: IQM, mean, probability of improvement, performance profiles.

The estimators of Agarwal et al. (NeurIPS 2021, "Deep RL at the edge of the statistical precipice"), as the
``rliable`` library defines them, on numpy alone (rliable pulls arch, statsmodels, scipy and seaborn for what is a
few array operations here). Scores are ``[runs, tasks]`` (a 1-D array is one task's runs):

- :func:`iqm`: the interquartile mean, the mean of the middle half of all runs x tasks after dropping
  ``floor(n / 4)`` scores at each end (``scipy.stats.trim_mean(scores, 0.25, axis=None)``, rliable's
  ``aggregate_iqm``; with fewer than 4 runs nothing is dropped and it is the mean);
- :func:`mean`: the mean over tasks of each task's mean over runs (rliable's ``aggregate_mean``);
- :func:`probability_of_improvement`: P(X > Y) for a run X of one learner and a run Y of another on the same task,
  ties counted half (the Mann-Whitney U statistic over m n), averaged over tasks;
- :func:`score_distribution`: the fraction of runs (x tasks) scoring above each threshold tau, the performance
  profile rliable draws by default.

Each has a stratified bootstrap interval (:func:`interval`, :func:`improvement_interval`, :func:`profile`): the
runs of each task are drawn again with replacement, task by task (rliable's ``StratifiedBootstrap``; the two
learners of a probability of improvement independently, ``StratifiedIndependentBootstrap``), and the interval is
the 2.5th and 97.5th percentiles of the statistic over the draws (the ``percentile`` method, rliable's default).
The draws come from a fixed seed, so a table written twice from the same runs gives the same figures.

Few runs give wide intervals, and with 3 runs the percentile interval still covers the truth less often than it
says (`bench/intervals.py --coverage` measures how often on simulated seeds): read them as the least uncertainty
there is, not as a guarantee.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

CONFIDENCE = 0.95
REPS = 50_000          # bootstrap draws of an IQM, a mean or a probability of improvement (rliable's default)
PROFILE_REPS = 2_000   # of a performance profile, a statistic per threshold (rliable's default too)
SEED = 0


@dataclass(frozen=True)
class Interval:
    """A point estimate with its bootstrap interval at ``confidence``, over ``runs`` runs (the fewest of the two
    learners' for a probability of improvement)."""

    point: float
    low: float
    high: float
    runs: int
    confidence: float = CONFIDENCE

    def text(self, digits: int = 1) -> str:
        """``point [low, high]``."""
        return f"{self.point:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def _scores(scores, what: str = "scores") -> np.ndarray:
    """``[runs, tasks]`` floats: a 1-D array is one task's runs; NaN, inf and empty are refused in one line."""
    a = np.asarray(scores, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{what}: expected [runs] or [runs, tasks] with at least one run, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{what}: every score must be a finite number, got {a.ravel()[~np.isfinite(a.ravel())][:3]}")
    return a


# --------------------------------------------------------------------------- the statistics, batched
# Each takes draws as [..., runs, tasks] and reduces the last two axes, so one call scores every bootstrap draw.
def _iqm(a: np.ndarray) -> np.ndarray:
    flat = a.reshape(*a.shape[:-2], -1)
    n = flat.shape[-1]
    cut = int(0.25 * n)  # scipy.stats.trim_mean's floor
    return np.sort(flat, axis=-1)[..., cut:n - cut].mean(axis=-1)


def _mean(a: np.ndarray) -> np.ndarray:
    return a.mean(axis=-2).mean(axis=-1)


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 per task, averaged over tasks: x [..., m, tasks], y [..., n, tasks]."""
    # (sign(x - y) + 1) / 2 is 1 for a win, 1/2 for a tie, 0 for a loss
    wins = np.sign(x[..., :, None, :] - y[..., None, :, :]).mean(axis=(-3, -2))
    return ((wins + 1) / 2).mean(axis=-1)


def _above(a: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """Fraction of runs x tasks above each tau: a [..., runs, tasks] -> [..., len(taus)]."""
    flat = a.reshape(*a.shape[:-2], -1)
    return (flat[..., None, :] > taus[:, None]).mean(axis=-1)


STATISTICS = {"iqm": _iqm, "mean": _mean}


def iqm(scores) -> float:
    """Interquartile mean over all runs x tasks (rliable's ``aggregate_iqm``)."""
    return float(_iqm(_scores(scores)))


def mean(scores) -> float:
    """Mean over tasks of the mean over runs (rliable's ``aggregate_mean``)."""
    return float(_mean(_scores(scores)))


def probability_of_improvement(scores_x, scores_y) -> float:
    """P(X > Y): a run of X beats a run of Y on the same task, ties counted half, averaged over tasks."""
    x, y = _scores(scores_x, "scores_x"), _scores(scores_y, "scores_y")
    _same_tasks(x, y)
    return float(_improvement(x, y))


def score_distribution(scores, taus) -> np.ndarray:
    """The performance profile: for each tau the fraction of runs x tasks scoring above it."""
    return _above(_scores(scores), np.asarray(taus, dtype=np.float64))


def _same_tasks(x: np.ndarray, y: np.ndarray) -> None:
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"the two learners' scores cover {x.shape[1]} and {y.shape[1]} tasks; they must cover the same")


# --------------------------------------------------------------------------- the bootstrap
def _draws(a: np.ndarray, reps: int, rng: np.random.Generator, chunk: int) -> Iterable[np.ndarray]:
    """Stratified resamples of ``a`` [runs, tasks], ``chunk`` at a time: [k, runs, tasks], each task's runs drawn
    with replacement from its own runs."""
    runs, tasks = a.shape
    cols = np.arange(tasks)
    for start in range(0, reps, chunk):
        k = min(chunk, reps - start)
        yield a[rng.integers(0, runs, size=(k, runs, tasks)), cols]


def _counts(rng: np.random.Generator, runs: int, reps: int, tasks: int) -> np.ndarray:
    """How often each of ``runs`` runs is drawn in each of ``reps`` x ``tasks`` resamples: [reps, tasks, runs]."""
    idx = rng.integers(0, runs, size=(reps * tasks, runs))
    flat = (np.arange(reps * tasks)[:, None] * runs + idx).ravel()
    return np.bincount(flat, minlength=reps * tasks * runs).reshape(reps, tasks, runs)


def _percentiles(values: np.ndarray, confidence: float) -> tuple[np.ndarray, np.ndarray]:
    tail = 100 * (1 - confidence) / 2
    return np.percentile(values, tail, axis=0), np.percentile(values, 100 - tail, axis=0)


def _check(reps: int, confidence: float) -> None:
    if isinstance(reps, bool) or not isinstance(reps, (int, np.integer)) or reps < 1:
        raise ValueError(f"reps: bootstrap draws, an integer >= 1, got {reps!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence: a fraction in (0, 1), e.g. 0.95, got {confidence!r}")


def interval(scores, statistic: str = "iqm", reps: int = REPS, confidence: float = CONFIDENCE,
             seed: int = SEED) -> Interval:
    """``statistic`` ("iqm" or "mean") of ``scores`` with its stratified bootstrap percentile interval."""
    if statistic not in STATISTICS:
        raise ValueError(f"statistic: {statistic!r} is not one of {', '.join(STATISTICS)}")
    _check(reps, confidence)
    a, fn = _scores(scores), STATISTICS[statistic]
    rng = np.random.default_rng(seed)
    chunk = max(1, 2_000_000 // a.size)
    values = np.concatenate([fn(d) for d in _draws(a, reps, rng, chunk)])
    low, high = _percentiles(values, confidence)
    return Interval(float(fn(a)), float(low), float(high), a.shape[0], confidence)


def improvement_interval(scores_x, scores_y, reps: int = REPS, confidence: float = CONFIDENCE,
                         seed: int = SEED) -> Interval:
    """P(X > Y) with its interval, X's and Y's runs drawn again independently (each task on its own)."""
    _check(reps, confidence)
    x, y = _scores(scores_x, "scores_x"), _scores(scores_y, "scores_y")
    _same_tasks(x, y)
    (m, tasks), n = x.shape, y.shape[0]
    rng = np.random.default_rng(seed)
    # A resample only changes how often each run is drawn, so P over a draw is cx' W cy / (m n), with W the
    # wins (1, 1/2 for a tie, 0) of every pair of runs and cx, cy the draw's counts of each run: [reps, tasks, m|n].
    wins = (np.sign(x.T[:, :, None] - y.T[:, None, :]) + 1) / 2  # [tasks, m, n]
    cx, cy = _counts(rng, m, reps, tasks), _counts(rng, n, reps, tasks)
    values = np.einsum("rtm,tmn,rtn->rt", cx, wins, cy, optimize=True).mean(axis=-1) / (m * n)
    low, high = _percentiles(values, confidence)
    return Interval(float(_improvement(x, y)), float(low), float(high), min(m, n), confidence)


def profile(scores, taus, reps: int = PROFILE_REPS, confidence: float = CONFIDENCE,
            seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The performance profile at each tau with its pointwise interval: (fraction, low, high), each [len(taus)]."""
    _check(reps, confidence)
    a, taus = _scores(scores), np.asarray(taus, dtype=np.float64)
    rng = np.random.default_rng(seed)
    chunk = max(1, 2_000_000 // (a.size * max(1, taus.size)))
    values = np.concatenate([_above(d, taus) for d in _draws(a, reps, rng, chunk)])
    low, high = _percentiles(values, confidence)
    return _above(a, taus), low, high


def thresholds(score_sets, n: int = 201) -> np.ndarray:
    """``n`` evenly spaced taus from just below the lowest score of any learner to the highest."""
    every = np.concatenate([_scores(s).ravel() for s in score_sets])
    lo, hi = float(every.min()), float(every.max())
    pad = 0.02 * (hi - lo) if hi > lo else max(1.0, abs(lo) * 0.02)
    return np.linspace(lo - pad, hi + pad, n)
