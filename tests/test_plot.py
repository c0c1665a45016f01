"""softac plot: curves named by the settings that differ, seeds as one curve with a named band, --labels, and a
legend below the data. Run directories are written by hand (config.yaml + eval.csv) so every figure is known."""

import copy

import numpy as np
import pytest
import yaml

from softac import plot
from softac.cli import main
from softac.config import load_config, to_dict


def _configs():
    """TD3 and SAC configs sharing every setting the two learners have in common, but the learner."""
    td3 = to_dict(load_config("pendulum-td3"))
    sac = to_dict(load_config("pendulum"))
    sac["algo"].update({k: v for k, v in td3["algo"].items() if k in sac["algo"] and k != "name"})
    sac.update({k: v for k, v in td3.items() if k != "algo"})
    return sac, td3


def _run(path, cfg, returns, times, **run):
    """A run directory evaluated at env steps 1000, 2000, ... with ``returns`` at wall-clock ``times``."""
    cfg = copy.deepcopy(cfg)
    cfg["run"].update(run)
    path.mkdir(parents=True)
    (path / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    rows = [f"{1000 * (i + 1)},{r},{t}" for i, (r, t) in enumerate(zip(returns, times))]
    (path / "eval.csv").write_text("step,return_mean,time\n" + "\n".join(rows) + "\n")
    return path


@pytest.fixture
def runs(tmp_path):
    """SAC seeds 0 and 1, TD3 seeds 0 and 1, and TD3 with mean aggregation (seed 0), in that order. The seeds
    also differ in what cannot change a curve: run name, output folder, logging and checkpoint intervals."""
    sac, td3 = _configs()
    mean = copy.deepcopy(td3)
    mean["algo"]["aggregation"] = "mean"
    return [_run(tmp_path / "sac0", sac, [-100, -50], [10, 30], seed=0, name="a", out_dir="x"),
            _run(tmp_path / "sac1", sac, [-300, -150], [20, 40], seed=1, name="b", out_dir="y", log_every=7),
            _run(tmp_path / "td3_0", td3, [-800, -400], [5, 10], seed=0, checkpoint_every=3),
            _run(tmp_path / "td3_1", td3, [-600, -200], [5, 10], seed=1, progress=False),
            _run(tmp_path / "td3mean", mean, [-700, -300], [5, 10], seed=0)]


@pytest.fixture
def drawn(monkeypatch):
    """The figures plot functions save, kept to be read back."""
    figs = []
    save = plot.save_figure

    def keep(fig, out, title):
        figs.append(fig)
        return save(fig, out, title)

    monkeypatch.setattr(plot, "save_figure", keep)
    return figs


def _below_the_axes(fig) -> bool:
    """Whether the figure's legend lies below every panel in use, tick labels and axis labels included."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()  # a saved and closed figure keeps its layout, not its canvas
    top = fig.legends[0].get_window_extent(renderer).y1
    return all(top <= ax.get_tightbbox(renderer).y0 for ax in fig.axes if ax.axison)


def test_curves_are_labelled_by_the_settings_that_differ(runs):
    groups = plot.group_runs(runs)
    # SAC's own keys (alpha, ...) and TD3's (policy_delay, ...) do not name curves: algo.name does. aggregation
    # is a key both have, so it names every curve.
    assert list(groups) == ["algo.name=sac, algo.aggregation=min", "algo.name=td3, algo.aggregation=min",
                            "algo.name=td3, algo.aggregation=mean"]
    assert [[d.name for d in ds] for ds in groups.values()] == [["sac0", "sac1"], ["td3_0", "td3_1"], ["td3mean"]]


def test_a_different_run_length_is_a_different_setting(runs, tmp_path):
    sac, _ = _configs()
    longer = _run(tmp_path / "sac_long", sac, [-90, -40], [10, 20], seed=2, total_steps=99_000)
    groups = plot.group_runs(runs[:2] + [longer])
    assert list(groups) == ["run.total_steps=10000", "run.total_steps=99000"]
    # one setting alone: its env and learner
    assert list(plot.group_runs(runs[:2])) == ["Pendulum-v1 sac"]


def test_plot_draws_mean_and_band_over_seeds_and_names_them_below_the_axes(runs, tmp_path, drawn):
    out = tmp_path / "curves.png"
    assert main(["plot", *map(str, runs), "--out", str(out), "--labels", "SAC", "TD3", "TD3 mean"]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG"
    fig = drawn[-1]
    steps, time = fig.axes[:2]
    # SAC: seeds (-100, -50) and (-300, -150) at steps 1000, 2000 -> mean (-200, -100), std (100, 50)
    assert np.allclose(steps.lines[0].get_xdata(), [1000, 2000])
    assert np.allclose(steps.lines[0].get_ydata(), [-200, -100])
    band = steps.collections[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(band.min(), -300) and np.isclose(band.max(), -50)
    # against wall-clock time, on the times both seeds cover: at 20 s seed 0 is halfway (-75), seed 1 starts (-300);
    # at 30 s seed 0 ends (-50), seed 1 is halfway (-225)
    assert np.allclose(time.lines[0].get_xdata(), [20, 30])
    assert np.allclose(time.lines[0].get_ydata(), [-187.5, -137.5])

    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["SAC [2 seeds]", "TD3 [2 seeds]", "TD3 mean [1 seed]"]
    assert legend.get_title().get_text() == "line: mean over the seeds in [ ]; shaded: ± 1 std over the seeds"
    assert fig._suptitle.get_text() == "Pendulum-v1"
    assert _below_the_axes(fig)


def test_the_band_is_named_for_the_seed_count(runs, tmp_path, drawn):
    plot.plot_runs(runs[:4], tmp_path / "c.png")
    legend = drawn[-1].legends[0]
    assert [t.get_text() for t in legend.get_texts()] == ["algo.name=sac", "algo.name=td3"]
    assert legend.get_title().get_text() == "line: mean over 2 seeds; shaded: ± 1 std over the seeds"
    plot.plot_runs(runs[::2], tmp_path / "d.png")
    assert drawn[-1].legends[0].get_title().get_text() == "one seed per curve (no band)"


def test_a_wrong_label_count_says_which_groups_there_are(runs, tmp_path, capsys):
    out = tmp_path / "curves.png"
    assert main(["plot", *map(str, runs), "--out", str(out), "--labels", "SAC", "TD3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and not out.exists()
    assert err.startswith("error: --labels: 2 given for 3 groups of runs; give one per group, in this order: "
                          "(1) algo.name=sac, algo.aggregation=min [sac0, sac1]; ")
    assert "(3) algo.name=td3, algo.aggregation=mean [td3mean]" in err
    assert main(["plot", *map(str, runs), "--out", str(out), "--labels", "a", "b", "a"]) == 2
    assert "'a' is given twice" in capsys.readouterr().err


def test_compare_groups_keep_their_names_and_the_training_legend_is_below(runs, tmp_path, drawn):
    groups = {"SAC": runs[:2], "TD3": runs[2:4]}
    train = "step,episode_return,episode_length,loss_q\n1000,-500,200,2.0\n2000,-300,200,1.0\n"
    for d in runs[:4]:
        (d / "train.csv").write_text(train)
    plot.plot_runs(runs[:4], tmp_path / "c.png", "report", groups=groups)
    assert [t.get_text() for t in drawn[-1].legends[0].get_texts()] == ["SAC", "TD3"]
    assert drawn[-1]._suptitle.get_text() == "report"
    plot.plot_training(groups, tmp_path / "t.png", "report")
    assert [t.get_text() for t in drawn[-1].legends[0].get_texts()] == ["SAC", "TD3"]
    assert _below_the_axes(drawn[-1])
