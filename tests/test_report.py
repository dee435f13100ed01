"""Reading sweeps: `report` rows equal a hand computation, `--by` pools, IQM and bootstrap
intervals, `plot` and `--heatmap` figures, and merged shards keep their tables."""

import json

import chex
import numpy as np
import pytest

from twoobserve_jax.analysis import report
from twoobserve_jax.analysis import statistics as analysis
from twoobserve_jax.cli.parser import main
from twoobserve_jax.files.results import load_result

ALPHAS, EPSILONS = (0.05, 0.3), (0.05, 0.1, 0.3)
RUN = ["run", "--map", "tunnel_to_goal", "--learner", "il", "--seeds", "4", "--episodes", "40",
       "--max-steps", "3000", "--grid", f"alpha={','.join(map(str, ALPHAS))}",
       "--grid", f"epsilon={','.join(map(str, EPSILONS))}", "--quiet", "--no-cache"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "sweep"
    assert main([*RUN, "--save-tables", "--out", str(out)]) == 0
    return out


def test_iqm_and_bootstrap_match_a_hand_computation():
    x = np.array([3.0, 1.0, 2.0, 4.0, 8.0, 5.0, 7.0, 6.0, 9.0, 10.0])
    # floor(10 / 4) = 2 dropped at each end: the mean of 3..8.
    assert analysis.iqm(x) == pytest.approx(np.mean([3, 4, 5, 6, 7, 8]))
    assert analysis.iqm(np.arange(8.0)) == pytest.approx(np.mean([2, 3, 4, 5]))
    # The interval by hand: the same resamples, the IQM of each, the 2.5 / 97.5 percentiles.
    index = analysis.bootstrap_indices(np.zeros(10), 500, seed=7)
    by_hand = np.array([analysis.iqm(x[i]) for i in index])
    estimate, low, high = analysis.aggregate(x, "iqm", reps=500, seed=7)
    assert estimate == pytest.approx(5.5)
    assert low == pytest.approx(np.percentile(by_hand, 2.5))
    assert high == pytest.approx(np.percentile(by_hand, 97.5))
    assert low < estimate < high
    # Reproducible: the same call gives the same interval.
    assert analysis.aggregate(x, "iqm", reps=500, seed=7)[1] == low
    # A stratified bootstrap draws each stratum's rows from that stratum only.
    strata = np.array([0] * 4 + [1] * 6)
    drawn = analysis.bootstrap_indices(strata, 50, seed=1)
    assert (drawn[:, :4] < 4).all() and (drawn[:, 4:] >= 4).all()
    # minmax: the mean and the range.
    m, lo, hi = analysis.aggregate(x, "minmax")
    assert (m, lo, hi) == (x.mean(), 1.0, 10.0)


def test_one_outlier_seed_moves_the_iqm_less_than_the_mean():
    seeds = np.array([10.0, 11, 12, 10, 11, 12, 10, 11, 12, 11])
    trapped = seeds.copy()
    trapped[3] = 10_000.0  # one trapped seed
    mean_shift = trapped.mean() - seeds.mean()
    iqm_shift = analysis.iqm(trapped) - analysis.iqm(seeds)
    assert abs(iqm_shift) < abs(mean_shift) / 100
    _, low, _ = analysis.aggregate(trapped, "iqm")
    assert low > 0  # never the negative lower edge a t-interval gives on a log axis


def test_report_rows_equal_the_statistic_by_hand(sweep, capsys):
    metrics, config = load_result(sweep)
    chex.assert_shape(metrics["steps"], (len(ALPHAS) * len(EPSILONS), 4, 40))
    rows = report.sweep_table(sweep, tail=10)
    assert len(rows) == 6
    assert [(r["alpha"], r["epsilon"]) for r in rows] == [(a, e) for a in ALPHAS for e in EPSILONS]
    for g, row in enumerate(rows):
        for name in report.REPORTED:
            per_seed = metrics[name][g, :, -10:].astype(float).mean(1)
            assert row[name] == pytest.approx(analysis.iqm(per_seed)), (g, name)
            assert row[f"{name}_low"] <= row[name] <= row[f"{name}_high"]
        assert row["useful_steps"] == int(metrics["steps"][g].sum())
        assert row["truncated_fraction"] == pytest.approx(metrics["truncated"][g].mean())
        assert row["runs"] == 4
    mean_rows = report.sweep_table(sweep, tail=10, statistic="mean")
    assert mean_rows[2]["steps"] == pytest.approx(metrics["steps"][2, :, -10:].mean())
    # The CLI prints the same table, and sorts.
    assert main(["report", str(sweep), "--tail", "10", "--sort", "steps"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n| 0.") == 6 and "interquartile mean" in out
    ordered = report.sweep_table(sweep, tail=10, sort="steps")
    assert [r["steps"] for r in ordered] == sorted(r["steps"] for r in rows)


def test_report_by_pools_the_other_axes(sweep, tmp_path):
    metrics, _ = load_result(sweep)
    rows = report.sweep_table(sweep, tail=10, by="alpha", statistic="mean")
    assert [r["alpha"] for r in rows] == list(ALPHAS) and set(rows[0]) >= {"alpha", "steps"}
    assert "epsilon" not in rows[0]
    for i, row in enumerate(rows):
        points = [i * len(EPSILONS) + j for j in range(len(EPSILONS))]
        pooled = metrics["steps"][points][:, :, -10:].astype(float).mean(-1).ravel()
        assert row["steps"] == pytest.approx(pooled.mean())
        assert row["runs"] == 12
        assert row["useful_steps"] == int(metrics["steps"][points].sum())
    iqm_rows = report.sweep_table(sweep, tail=10, by="epsilon")
    pooled = metrics["steps"][[0, 3]][:, :, -10:].astype(float).mean(-1).ravel()
    assert iqm_rows[0]["steps"] == pytest.approx(analysis.iqm(pooled))
    csv_path, json_path = tmp_path / "t.csv", tmp_path / "t.json"
    assert main(["report", str(sweep), "--by", "alpha", "--csv", str(csv_path),
                 "--json", str(json_path)]) == 0
    assert csv_path.read_text().splitlines()[0].startswith("alpha,steps,steps_low")
    assert len(json.loads(json_path.read_text())["rows"]) == 2
    # Existing files are refused without --force; an unknown axis is a clear error.
    assert main(["report", str(sweep), "--csv", str(csv_path)]) == 2
    assert main(["report", str(sweep), "--by", "gamma"]) == 2


def test_plot_and_heatmap_write_pngs(sweep, tmp_path):
    for args in (["--metric", "steps"], ["--by", "epsilon", "--metric", "collisions"],
                 ["--heatmap", "alpha,epsilon"]):
        out = tmp_path / f"{args[1]}.png"
        assert main(["plot", str(sweep), *args, "--out", str(out)]) == 0
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert main(["plot", str(sweep), "--heatmap", "alpha", "--out", str(tmp_path / "x.png")]) == 2
    assert main(["plot", str(sweep), "--out", str(tmp_path / "steps.png")]) == 2  # exists


def test_plot_of_a_one_axis_grid(tmp_path):
    out = tmp_path / "one"
    assert main(["run", "--map", "isr", "--learner", "2observe", "--seeds", "2", "--episodes",
                 "20", "--grid", "lam=0.01,0.05,0.1", "--quiet", "--no-cache", "--out",
                 str(out)]) == 0
    png = tmp_path / "one.png"
    assert main(["plot", str(out), "--metric", "coordinations", "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000


def test_merged_shards_keep_their_tables(tmp_path, sweep):
    parts = []
    for i in range(2):
        parts.append(tmp_path / f"part{i}")
        assert main([*RUN, "--save-tables", "--shard", f"{i}/2", "--out", str(parts[-1])]) == 0
    assert main(["merge", *map(str, parts), "--out", str(tmp_path / "merged")]) == 0
    with np.load(sweep / "tables.npz") as whole, \
            np.load(tmp_path / "merged" / "tables.npz") as merged:
        chex.assert_trees_all_equal(dict(whole), dict(merged))
    assert report.sweep_table(tmp_path / "merged", tail=10) == report.sweep_table(sweep,
                                                                                    tail=10)


def test_the_same_figure_gives_the_same_bytes(tmp_path):
    """No date and no random ids in a figure: a reproduced result shows as unchanged."""
    import matplotlib.pyplot as plt

    from twoobserve_jax.analysis.plots import save

    def draw(folder):
        folder.mkdir()
        fig, ax = plt.subplots()
        ax.fill_between([0, 1, 2], [0, 1, 0], [1, 2, 1], alpha=0.3)  # clip paths take ids
        ax.plot([0, 1, 2], [1, 3, 2], label="a")
        ax.legend()
        save(fig, [folder / "f.svg", folder / "f.png"])
        plt.close(fig)
        return [(folder / name).read_bytes() for name in ("f.svg", "f.png")]

    first, second = draw(tmp_path / "one"), draw(tmp_path / "two")
    assert first == second
    assert b"<dc:date>" not in first[0]
