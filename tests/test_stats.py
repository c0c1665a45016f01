"""softac.stats: the estimators on hand-made run sets, rliable's figures on the same sets, and coverage on
simulated seeds."""

import numpy as np
import pytest

from softac import stats as S

# Hand-made run sets, and what rliable 1.2.0 (arch 7.2.0) gives for them with get_interval_estimates(...,
# reps=50000) and create_performance_profile (reps=2000), percentile intervals.
X = [10.0, 12.0, 15.0, 30.0, 31.0, 33.0, 90.0]  # 7 runs of one task
Y = [11.0, 14.0, 20.0, 21.0, 25.0]
TWO = [[1.0, 5.0], [2.0, 6.0], [3.0, 9.0], [4.0, 7.0], [10.0, 8.0], [0.0, 1.0]]  # 6 runs x 2 tasks
RLIABLE = {  # (set, statistic): (point, low, high)
    ("X", "iqm"): (24.2, 14.0, 54.2), ("X", "mean"): (31.5714, 16.7143, 53.1429),
    ("Y", "iqm"): (18.3333, 12.0, 23.6667), ("Y", "mean"): (18.2, 13.6, 22.4),
    ("TWO", "iqm"): (4.5, 2.3333, 7.0), ("TWO", "mean"): (4.6667, 3.0833, 6.4167),
}


def test_iqm_of_known_sets():
    # 8 runs: floor(8/4) = 2 dropped at each end, the mean of 3, 4, 5, 6.
    assert S.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)
    assert S.iqm([1, 2, 3, 100]) == pytest.approx(2.5)   # one run dropped at each end: the outlier goes
    assert S.iqm([1, 2, 100]) == pytest.approx(103 / 3)  # under 4 runs nothing is dropped (scipy's trim_mean)
    # Over runs x tasks together: 12 scores, 3 dropped at each end.
    assert S.iqm(TWO) == pytest.approx(np.mean(sorted(np.ravel(TWO))[3:9]))
    assert S.mean(TWO) == pytest.approx(np.mean(np.mean(TWO, axis=0)))


def test_probability_of_improvement_by_hand():
    # (3>1) + (3=3)/2 + (4>1) + (4>3) over 4 pairs
    assert S.probability_of_improvement([3, 4], [1, 3]) == pytest.approx(3.5 / 4)
    assert S.probability_of_improvement([1, 3], [3, 4]) == pytest.approx(0.5 / 4)
    assert S.probability_of_improvement(X, X) == pytest.approx(0.5)
    # per task, then averaged: task 0 X always wins, task 1 always loses
    assert S.probability_of_improvement([[5, 0], [6, 1]], [[1, 8], [2, 9]]) == pytest.approx(0.5)


@pytest.mark.parametrize("name,statistic", sorted(RLIABLE))
def test_intervals_match_rliable(name, statistic):
    got = S.interval({"X": X, "Y": Y, "TWO": TWO}[name], statistic)
    point, low, high = RLIABLE[(name, statistic)]
    assert got.point == pytest.approx(point, abs=1e-3)
    # Another random stream: the percentiles of 50,000 draws agree to Monte Carlo error.
    spread = high - low
    assert got.low == pytest.approx(low, abs=0.02 * spread)
    assert got.high == pytest.approx(high, abs=0.02 * spread)


def test_improvement_and_profile_match_rliable():
    poi = S.improvement_interval(X, Y)
    assert (poi.point, poi.low, poi.high) == pytest.approx((0.65714, 0.28571, 0.94286), abs=0.015)
    frac, low, high = S.profile(X, [12.0, 20.0, 31.0])
    assert frac == pytest.approx([5 / 7, 4 / 7, 2 / 7])
    assert low == pytest.approx([3 / 7, 1 / 7, 0.0], abs=1e-9)
    assert high == pytest.approx([1.0, 6 / 7, 4 / 7], abs=1e-9)


def test_same_runs_same_interval():
    assert S.interval(X, "iqm", reps=500) == S.interval(X, "iqm", reps=500)


@pytest.mark.parametrize("statistic", ["iqm", "mean"])
def test_interval_covers_the_truth_at_about_the_stated_rate(statistic):
    # 300 experiments of 20 seeds each from N(50, 10): the population's IQM and mean are both 50. A 95 % interval
    # should hold 50 in about 95 % of them (the percentile bootstrap runs a little under at 20 runs).
    rng = np.random.default_rng(123)
    seeds = rng.normal(50.0, 10.0, size=(300, 20))
    hits = [(iv := S.interval(s, statistic, reps=1000, seed=k)).low <= 50.0 <= iv.high for k, s in enumerate(seeds)]
    assert 0.90 <= np.mean(hits) <= 0.98
    # ... and a 50 % interval about half the time: the rate follows the stated confidence, not a fixed width.
    half = [(iv := S.interval(s, statistic, reps=1000, confidence=0.5, seed=k)).low <= 50.0 <= iv.high
            for k, s in enumerate(seeds)]
    assert 0.40 <= np.mean(half) <= 0.60


def test_improvement_interval_covers_the_truth():
    # X ~ N(1, 1), Y ~ N(0, 1): P(X > Y) = Phi(1 / sqrt(2)) = 0.7602
    rng = np.random.default_rng(7)
    truth = 0.760250
    hits = []
    for k in range(200):
        iv = S.improvement_interval(rng.normal(1, 1, 15), rng.normal(0, 1, 15), reps=1000, seed=k)
        hits.append(iv.low <= truth <= iv.high)
    assert 0.88 <= np.mean(hits) <= 0.99


def test_few_runs_give_wide_intervals():
    # 3 runs: every draw of the same run thrice has chance 1/27 > 2.5 %, so the interval is the runs' whole range.
    three = S.interval([100.0, 300.0, 500.0], "mean")
    assert (three.low, three.high) == (100.0, 500.0)
    assert three.text() == f"300.0 [{three.low:.1f}, {three.high:.1f}]"


@pytest.mark.parametrize("bad,match", [([], "at least one run"), ([1.0, float("nan")], "finite"),
                                       ([[[1.0]]], "shape")])
def test_bad_scores_are_one_line_errors(bad, match):
    with pytest.raises(ValueError, match=match):
        S.interval(bad)


def test_bad_arguments():
    with pytest.raises(ValueError, match="statistic"):
        S.interval(X, "median")
    with pytest.raises(ValueError, match="confidence"):
        S.interval(X, confidence=95)
    with pytest.raises(ValueError, match="same"):
        S.probability_of_improvement(TWO, X)
