"""Monte Carlo sweeps: the draws (reproducible, independent of n and of order), the checks of the
[sweep] monte_carlo table, and a study's statistics against the physics of a detuned plant."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_sweep import small_experiment

from hil import Experiment, ExperimentError
from hil.experiment.monte_carlo import MonteCarlo, draw
from hil.results.sweep_stats import describe, statistics
from hil.running.sweep import run_sweep

VARY = {"bench.as_built.R_R": {"normal": [1.0, 0.2]}, "sensors.current_noise": {"uniform": [0.0, 0.01]}}


def _base(**over):
    return small_experiment(**{"seed": 4, **over})


def test_draws_are_reproducible_and_do_not_depend_on_n():
    mc = MonteCarlo().check({"n": 3, "seed": 7, "vary": VARY})
    big = MonteCarlo().check({"n": 300, "seed": 7, "vary": VARY})
    assert [draw(mc, i) for i in range(3)] == [draw(big, i) for i in range(3)]
    draws = [draw(big, i) for i in range(300)]
    assert len({d["seed"] for d in draws}) == 300          # each draw its own noise seed
    r = np.array([d["bench.as_built.R_R"] for d in draws])
    u = np.array([d["sensors.current_noise"] for d in draws])
    # 300 draws: the sample mean within 4 standard errors, the std within 20 %
    assert abs(r.mean() - 1.0) < 4 * 0.2 / np.sqrt(300) and 0.8 < r.std() / 0.2 < 1.2
    assert 0.0 <= u.min() and u.max() <= 0.01 and abs(u.mean() - 0.005) < 4 * 0.01 / np.sqrt(12 * 300)
    other = MonteCarlo().check({"n": 3, "seed": 8, "vary": VARY})
    assert draw(other, 0) != draw(mc, 0)
    fixed = MonteCarlo().check({"n": 3, "vary": VARY, "vary_seed": False})
    assert "seed" not in draw(fixed, 0)


@pytest.mark.parametrize("table, message", [
    ({"n": 0, "vary": VARY}, r"n: expected an integer"),
    ({"n": 2, "vary": VARY, "seeds": 1}, r"unknown key.*seeds"),
    ({"n": 2, "vary": {"sensors.current_noise": {"gauss": [0, 1]}}}, r"'sensors.current_noise'.*one of"),
    ({"n": 2, "vary": {"sensors.current_noise": {"uniform": [0.1, 0.0]}}}, r"uniform.*not a distribution"),
    ({"n": 2, "vary": {"sensors.current_noise": {"normal": [0.1]}}}, r"two finite numbers"),
    ({"n": 2, "vary": {}, "vary_seed": False}, r"vary: expected"),
    ({"n": 2, "vary": VARY, "lost_speed_error": 0}, r"lost_speed_error"),
    ({"n": 2, "vary": {"sensors.current_nose": {"normal": [0.0, 0.01]}}}, r"current_nose: unknown key"),
])
def test_bad_monte_carlo_tables_name_what_is_wrong(table, message):
    with pytest.raises(ExperimentError, match=message):
        Experiment.from_dict(_base(sweep={"monte_carlo": table}))


def test_a_draw_out_of_its_keys_range_fails_alone_and_draw_0_is_checked_at_load(tmp_path):
    """Draw 0 of every variant is validated when the file loads; a later draw out of its key's
    range is a failed run, reported with the refusal, and the others run."""
    with pytest.raises(ExperimentError, match=r"#0.*as_built.*R_R"):
        Experiment.from_dict(_base(sweep={"monte_carlo": {"n": 3, "seed": 0, "vary": {
            "bench.as_built.R_R": {"uniform": [-1.0, 2.0]}}}}))     # draw 0: -0.19
    exp = Experiment.from_dict(_base(duration=0.15, metrics={}, sweep={"monte_carlo": {"n": 3, "seed": 7, "vary": {
        "bench.as_built.R_R": {"uniform": [-1.0, 2.0]}}}}))          # draws 1.69, -0.66, 0.34
    res = run_sweep(exp, tmp_path, log=lambda *a: None)
    rows = res.summary["rows"]
    assert [r["ended"] for r in rows] == ["completed", "failed", "completed"]
    assert res.summary["failed"] == ["#1"] and "R_R" in rows[1]["error"]
    assert "R_R" in (tmp_path / rows[1]["dir"] / "error.txt").read_text()
    st = res.summary["monte_carlo"]["statistics"][0]
    assert st["draws"] == 3 and st["failed"] == 1


def test_variants_times_draws_label_and_share_their_draws():
    exp = Experiment.from_dict(_base(sweep={"variants": [{"label": "a", "set": {}},
                                                         {"label": "b", "set": {"sensors.current_noise": 0.0}}],
                                            "monte_carlo": {"n": 3, "seed": 2, "vary": VARY}}))
    runs = list(exp.iter_variants())
    assert exp.n_variants == 6 == len(runs)
    assert [r[0] for r in runs] == ["a #0", "a #1", "a #2", "b #0", "b #1", "b #2"]
    assert [r[2] for r in runs[:2]] == [{"group": "a", "point": 0, "draw": 0}, {"group": "a", "point": 0, "draw": 1}]
    # common random numbers: draw i of every variant is the same bench; the variant's own keys win
    assert runs[1][1]["bench.as_built.R_R"] == runs[4][1]["bench.as_built.R_R"]
    assert runs[4][1]["sensors.current_noise"] == 0.0 != runs[1][1]["sensors.current_noise"]
    assert runs[1][3].config["bench"]["as_built"]["R_R"] == runs[1][1]["bench.as_built.R_R"]


def test_describe_gives_the_textbook_figures():
    d = describe([1.0, 2.0, 3.0, 4.0])
    assert d["mean"] == 2.5 and d["std"] == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    assert d["p50"] == 2.5 and d["min"] == 1.0 and d["max"] == 4.0
    t3 = 3.182446305284263          # Student's t(0.975, 3 degrees of freedom)
    assert d["ci95"] == pytest.approx([2.5 - t3 * d["std"] / 2, 2.5 + t3 * d["std"] / 2])
    assert describe([1.0])["ci95"] is None


@pytest.mark.slow
def test_a_study_of_a_plant_off_its_nameplate_shows_the_current_models_sensitivity(tmp_path):
    """The current model (the firmware's nominal R_R) on plants whose rotor resistance is drawn:
    its flux error follows the drawn R_R, and the statistics are those of the rows."""
    exp = Experiment.from_dict(_base(sweep={"monte_carlo": {"n": 5, "seed": 3, "vary": {
        "bench.as_built.R_R": {"uniform": [0.6, 1.6]}}}}))
    res = run_sweep(exp, tmp_path, figures=True, log=lambda *a: None)
    s = json.loads((tmp_path / "metrics.json").read_text())
    rows = s["rows"]
    assert s["runs"] == s["done"] == 5 and s["ended"] == "completed" and not s["failed"]
    assert [r["draw"] for r in rows] == list(range(5)) and all(r["group"] is None for r in rows)
    r_r = np.array([r["set"]["bench.as_built.R_R"] for r in rows])
    flux = np.array([r["errors"]["current_model"]["flux_mean"] for r in rows])
    # the error is the detuning's, not noise: it rises with the drawn R_R, through 0 at the nameplate
    assert list(np.argsort(r_r)) == list(np.argsort(flux))
    assert np.all(np.sign(flux[np.abs(r_r - 1) > 0.05]) == np.sign(r_r - 1)[np.abs(r_r - 1) > 0.05])
    st = s["monte_carlo"]["statistics"]
    assert len(st) == 1 and st[0]["draws"] == 5
    cm = st[0]["estimators"]["current_model"]
    assert cm["lost"] == 0 and cm["flux_mean"]["mean"] == pytest.approx(flux.mean())
    assert st == statistics(res.summary["rows"], s["monte_carlo"]["lost_speed_error"])
    for f in ("mc_cdf.png", "mc_scatter.png"):
        assert (tmp_path / f).stat().st_size > 10_000
    # a lost-loop threshold below every draw's error: every draw lost, no statistics kept
    lost = statistics(rows, 1e-9)[0]["estimators"]["current_model"]
    assert lost["lost_rate"] == 1.0 and lost["speed_mean"] == {"n": 0}


def test_a_trip_a_divergence_or_a_large_error_loses_the_loop_and_groups_are_by_variant():
    def row(point, group, w, **kw):
        return {"point": point, "group": group, "ended": "completed", "trips": [], "divergences": {},
                "errors": {"e": {"speed_mean": w, "speed_rms": abs(w), "speed_max_abs": abs(w),
                                 "flux_mean": 0.0, "flux_std": 0.0}}, **kw}
    rows = [row(0, "a", 0.1), row(0, "a", 0.2), row(0, "a", 0.1, trips=[3]),
            row(0, "a", 0.1, divergences={"e": 1}), row(0, "a", 50.0), row(0, "a", 0.1, ended="safe"),
            row(1, "a", 0.3), row(1, "a", 0.5, error="x", errors={})]        # a second variant of the same label
    st = statistics(rows, 10.0)
    assert [(g["group"], g["draws"], g["failed"]) for g in st] == [("a", 6, 0), ("a", 2, 1)]
    e = st[0]["estimators"]["e"]
    assert e["lost"] == 4 and e["lost_rate"] == pytest.approx(4 / 6)
    assert e["speed_mean"]["n"] == 2 and e["speed_mean"]["mean"] == pytest.approx(0.15)
    assert st[1]["estimators"]["e"]["lost"] == 0 and st[1]["estimators"]["e"]["speed_mean"]["ci95"] is None


def test_the_figures_of_a_two_key_grid_with_and_without_draws(tmp_path):
    """A 2 x 2 grid draws a heat map (of the means over the draws, with Monte Carlo), the draws'
    CDFs, scatter and bands; a summary without estimators draws what it can, without failing."""
    from hil.results.sweep_figures import draw_sweep_figures

    def row(point, a, b, draw, w):
        return {"label": f"a={a}, b={b} #{draw}", "point": point, "group": f"a={a}, b={b}", "draw": draw,
                "set": {"seed": draw, "x.y": 0.1 * draw, "k.a": a, "k.b": b}, "ended": "completed",
                "errors": {"e": {"speed_mean": w, "speed_rms": abs(w), "speed_max_abs": abs(w),
                                 "flux_mean": w / 100, "flux_std": 0.0}}}
    grid = [(1.0, 1.0), (1.0, 2.0), (2.0, 1.0), (2.0, 2.0)]
    rows = [row(p, a, b, d, a * b + 0.1 * d) for p, (a, b) in enumerate(grid) for d in range(2)]
    mc = {"n": 2, "seed": 1, "vary_seed": True, "lost_speed_error": 10.0, "vary": {"x.y": {"uniform": [0, 1]}},
          "statistics": statistics(rows, 10.0)}
    summary = {"experiment": "t", "rows": rows, "monte_carlo": mc}
    made = {p.name for p in draw_sweep_figures(summary, tmp_path)}
    assert made == {"mc_cdf.png", "mc_scatter.png", "mc_bands.png", "heatmap.png"}
    plain = [{**r, "set": {"k.a": r["set"]["k.a"], "k.b": r["set"]["k.b"]}} for r in rows if r["draw"] == 0]
    (tmp_path / "plain").mkdir()
    assert {p.name for p in draw_sweep_figures({"experiment": "t", "rows": plain}, tmp_path / "plain")} == {
        "heatmap.png"}
    empty = [{**r, "errors": {}} for r in plain]
    assert draw_sweep_figures({"experiment": "t", "rows": empty}, tmp_path / "plain") == []
