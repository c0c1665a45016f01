"""The progress bar's rate and ETA count the steps that update, not the fast random warm-up before them."""

import types

import pytest

from softac import log


@pytest.fixture
def clock(monkeypatch):
    """The progress bar's clock, set by hand: ``clock.now = 12.0``."""
    clock = types.SimpleNamespace(now=0.0)
    monkeypatch.setattr(log, "time", types.SimpleNamespace(perf_counter=lambda: clock.now))
    return clock


def _figures(progress):
    fields = progress.bar.tasks[0].fields
    return round(fields["rate"]), fields["eta"]


def test_eta_counts_the_steps_after_the_warm_up(clock):
    progress = log.Progress(total=10_000, warmup=1_000, label="test")
    try:
        # 1000 random steps in 1 s: a rate over them would promise 9000 / 1000 = 9 s for the rest
        clock.now = 0.5
        progress.update(500)
        assert _figures(progress) == (1000, "-:--:-- (warm-up)")
        clock.now = 1.0
        progress.update(1_000)  # the first step that updates
        clock.now = 1.5
        progress.update(1_050)
        assert _figures(progress)[1] == "-:--:--"  # half a second of updating steps is too few to tell
        # then 100 steps/s: 8800 steps left take 88 s
        clock.now = 3.0
        progress.update(1_200)
        assert _figures(progress) == (100, "0:01:28")
        clock.now = 63.0
        progress.update(7_200, last_eval=-150.0)
        assert _figures(progress) == (100, "0:00:28")
        assert progress.bar.tasks[0].fields["eval"] == "-150.0"
        progress.update(10_000)
        assert _figures(progress)[1] == "0:00:00"
    finally:
        progress.close()


def test_the_first_updates_one_off_cost_fades_out_of_the_eta(clock):
    progress = log.Progress(total=10_000, warmup=1_000)
    try:
        clock.now = 1.0
        progress.update(1_000)
        clock.now = 21.0
        progress.update(1_010)  # the first updates wait 20 s for torch.compile
        for i in range(1, 81):  # then 100 steps/s for 40 s, redrawn every half second
            clock.now = 21.0 + i / 2
            progress.update(1_010 + 50 * i)
        # at 61 s, step 5010: since the half-way time (31 s, step 2010) 3000 steps in 30 s, so 4990 steps left
        # take 49.9 s; the average since the warm-up ended (4010 steps in 60 s) would say 75 s
        assert _figures(progress) == (100, "0:00:50")
    finally:
        progress.close()


def test_a_run_resumed_past_its_warm_up_times_from_its_start(clock):
    clock.now = 100.0
    progress = log.Progress(total=50_000, start=20_000, warmup=5_000)
    try:
        clock.now = 130.0
        progress.update(23_000)  # 100 steps/s since the resume: 27000 steps left take 270 s
        assert _figures(progress) == (100, "0:04:30")
    finally:
        progress.close()


def test_no_warm_up_times_every_step(clock):
    progress = log.Progress(total=4_000_000, warmup=0)
    try:
        clock.now = 2.0
        progress.update(2_000)  # 1000 steps/s: 3998000 steps left take 3998 s = 1:06:38
        assert _figures(progress) == (1000, "1:06:38")
    finally:
        progress.close()
