"""The figures of every model (issue #11, part 5): one-step error around touch-downs, rollout
error against horizon, ratio-to-persistence bars. On a synthetic walk (alternating legs, known
errors), so that the curves have known values; data that cannot give a figure raise ValueError
and write nothing."""

from __future__ import annotations

import numpy as np
import pytest

from bipedsym.learn.evaluation import SIGNALS, Input, evaluate, touchdowns
from bipedsym.pipeline import figures as plots
from bipedsym.pipeline import model_figures as mf
from bipedsym.pipeline import train

DT = 0.005
STEP = 0.3  # s between touch-downs (left, right, left, ...)


def synthetic_walk(seconds: float = 8.0, *, contact: np.ndarray | None = None) -> dict:
    """A walk-shaped data set: smooth q, each leg in contact 60 % of a 0.6 s stride, half a stride apart."""
    n = int(round(seconds / DT))
    t = (np.arange(n) + 1) * DT
    q = np.column_stack([0.8 * t] + [0.1 * (j + 1) * np.sin(2 * np.pi * t / (2 * STEP) + j) for j in range(6)])
    qd = np.gradient(q, DT, axis=0)
    if contact is None:
        phase = (t / (2 * STEP)) % 1.0
        contact = np.column_stack([phase < 0.6, ((phase + 0.5) % 1.0) < 0.6])
    return {"t": t, "q": q, "qd": qd, "M": np.zeros((n, 4)), "F": np.zeros((n, 4)), "contact": contact}


class Fake:
    """A model with the model API: one-step error `eps` (rad) on every coordinate, and `bump` more
    at the touch-down samples; rollouts that drift by `drift` (rad per sample), NaN from `nan_at`."""

    max_lag = 1

    def __init__(self, eps=1e-4, bump=0.0, drift=1e-4, nan_at=None, causal=False):
        self.eps, self.bump, self.drift, self.nan_at = eps, bump, drift, nan_at
        self.inputs = (Input("M", "M_L1", 1 if causal else 0), *(Input("q", c, 1) for c in SIGNALS["q"]))

    def predict(self, data):
        q = np.asarray(data["q"], dtype=float)
        out = q + self.eps
        out[touchdowns(data)] += self.bump
        out[0] = np.nan
        return out

    def rollout(self, data, start, steps):
        q = np.asarray(data["q"], dtype=float)
        out = q[start + 1:start + steps + 1] + self.drift * np.arange(1, steps + 1)[:, None]
        if self.nan_at is not None:
            out[self.nan_at:] = np.nan
        return out


@pytest.fixture
def walk():
    return synthetic_walk()


@pytest.fixture
def models():
    return {"state_model": Fake(eps=1e-4, bump=1e-2), "state_model_causal": Fake(eps=1e-3, causal=True),
            "other": Fake(eps=3e-4, drift=1e-3, nan_at=40)}


@pytest.fixture
def saved(monkeypatch):
    """The figures `save` is given: their titles, axes labels and legend entries, taken before closing."""
    shots = []
    real = plots.save

    def keep(fig, path, **kwargs):
        shots.append({"title": fig._suptitle.get_text() if fig._suptitle else "",
                      "axes": [(ax.get_title(), ax.get_xlabel(), ax.get_ylabel(), ax.get_yscale())
                               for ax in fig.axes if ax.get_visible()],
                      "legend": [t.get_text() for leg in fig.legends for t in leg.get_texts()]})
        return real(fig, path, **kwargs)

    monkeypatch.setattr(plots, "save", keep)
    return shots


def is_png(path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_touchdown_errors_are_the_models_errors_around_each_touch_down(walk, models):
    curves = mf.touchdown_errors(models, walk)
    assert np.allclose(curves["offset_s"][[0, -1]], [-0.05, 0.10])
    t = walk["t"][curves["touchdowns"]]
    assert len(t) == len(np.arange(3.3, 8.0 - 0.1, STEP)) and np.all((t > 3.0) & (t < 8.0))
    at = int(np.argmin(np.abs(curves["offset_s"])))
    for group in ("hips", "knees"):
        e = curves["errors"]["state_model"][group]
        assert np.allclose(np.delete(e, at, axis=1), 1e-4)  # eps everywhere, and the bump at the touch-down
        assert np.allclose(e[:, at], 1e-4 + 1e-2)
        assert np.allclose(curves["errors"]["state_model_causal"][group], 1e-3)
        assert np.all(curves["errors"]["persistence"][group] > 0)


def test_touchdown_figure_writes_a_png_with_title_units_and_every_model(walk, models, saved, tmp_path):
    path = mf.touchdown_error_figure(models, walk, tmp_path / "td.png", source="synthetic")
    assert is_png(path)
    (shot,) = saved
    assert shot["title"].startswith("One-step error around touch-downs (synthetic, 16 touch-downs in 3-20 s)")
    assert [a[1] for a in shot["axes"]] == ["time since touch-down [ms]"] * 2
    assert shot["axes"][0][2] == "one-step |error| [rad]" and shot["axes"][0][3] == "log"
    assert shot["legend"] == ["state_model (in-interval)", "state_model_causal (causal)", "other (in-interval)",
                              "persistence q[k-1] (median)", "touch-down (first sample in contact)"]


def test_rollout_errors_against_horizon_are_the_drift_over_the_range(walk, models):
    curves = mf.rollout_errors(models, walk, horizon_s=0.4, max_starts=5)
    h = curves["horizon_s"]
    assert len(h) == 80 and np.isclose(h[0], DT) and np.isclose(h[-1], 0.4)
    assert len(curves["starts"]) == 5 and np.isclose(curves["mean_step_s"], STEP)
    for c, span in curves["range"].items():
        assert np.allclose(curves["percent"]["state_model"][c], 100 * 1e-4 * np.arange(1, 81) / span)
    assert curves["diverged_at_s"] == {"state_model": None, "state_model_causal": None, "other": pytest.approx(0.205),
                                       "hold": None}
    assert np.all(np.isnan(curves["percent"]["other"]["alpha"][40:]))
    assert np.all(curves["percent"]["hold"]["alpha"][1:] > 0)  # holding the start's state is no model


def test_rollout_figure_writes_a_png_and_names_the_divergence(walk, models, saved, tmp_path):
    path = mf.rollout_horizon_figure(models, walk, tmp_path / "ro.png", source="synthetic", note="a note")
    assert is_png(path)
    (shot,) = saved
    assert shot["title"].endswith("\na note")
    assert len(shot["axes"]) == 6 and {a[3] for a in shot["axes"]} == {"log"}
    assert [a[0].split(" (")[0] for a in shot["axes"]] == ["$y_0$", r"$\alpha$", r"$\beta_L$", r"$\beta_R$",
                                                           r"$\gamma_L$", r"$\gamma_R$"]
    assert shot["axes"][0][2] == "rollout RMSE [% of range]" and shot["axes"][-1][1] == "horizon [s]"
    assert "other (in-interval), diverges at 0.205 s" in shot["legend"]
    assert "hold q[start] (persistence)" in shot["legend"]


def report_of(models, seeds=(1, 2)) -> dict:
    """metrics.json-shaped rows: each model evaluated one step ahead on each 'unseen' walk."""
    walks = {s: synthetic_walk(60.0) for s in seeds}
    return {name: {"causal": all(i.causal for i in m.inputs),
                   "unseen": {str(s): {"one_step": evaluate(w["q"], m.predict(w), w)} for s, w in walks.items()}}
            for name, m in models.items()}


def test_ratio_bars_read_the_reported_ratios_and_write_a_png(models, saved, tmp_path):
    rep = report_of(models)
    r = mf.ratios(rep)
    assert r["seeds"] == ["1", "2"] and r["windows"] == ["paper", "walking", "rough"]
    want = rep["state_model_causal"]["unseen"]["2"]["one_step"]["windows"]["rough"]["coordinates"]["gamma_L"]
    assert r["values"]["state_model_causal"]["rough"]["gamma_L"][1] == want["ratio"]["persistence"]
    assert r["causal"] == {"state_model": False, "state_model_causal": True, "other": False}
    path = mf.ratio_bars_figure(rep, tmp_path / "bars.png")
    assert is_png(path)
    (shot,) = saved
    assert "unseen terrain seeds 1, 2" in shot["title"]
    assert [a[0] for a in shot["axes"]] == ["paper window (0-20 s)", "walking window (3-20 s)",
                                            "rough window (20-60 s)"]
    assert {a[3] for a in shot["axes"]} == {"log"} and shot["axes"][0][2] == "persistence RMSE /\nmodel RMSE [-]"
    assert {"state_model (in-interval)", "state_model_causal (causal)", "each unseen seed",
            "1 = persistence q[k-1]"} <= set(shot["legend"])


@pytest.mark.parametrize("case", ["standing", "window", "short"])
def test_no_touch_down_in_the_window_is_a_clear_error_and_no_figure(models, tmp_path, case):
    if case == "standing":  # both feet down throughout: no touch-down at all
        walk, kwargs = synthetic_walk(contact=np.ones((1600, 2), dtype=bool)), {}
    elif case == "window":  # touch-downs, but none in the window
        walk, kwargs = synthetic_walk(), {"window": (8.0, 20.0)}
    else:  # the walk ends before the window
        walk, kwargs = synthetic_walk(2.5), {}
    with pytest.raises(ValueError, match=r"no touch-down .*inside the window \((3|8)\.0, 20\.0\) s"):
        mf.touchdown_error_figure(models, walk, tmp_path / "td.png", **kwargs)
    with pytest.raises(ValueError, match=r"no touch-down inside the window .* leaves 0.4 s of rollout"):
        mf.rollout_horizon_figure(models, walk, tmp_path / "ro.png", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_a_horizon_longer_than_the_window_is_refused(walk, models):
    with pytest.raises(ValueError, match="leaves 6 s of rollout"):
        mf.rollout_errors(models, walk, horizon_s=6.0)


def test_ratio_bars_without_an_unseen_seed_are_refused(models, tmp_path):
    rep = {name: {"causal": False, "unseen": {}} for name in models}
    with pytest.raises(ValueError, match="no model has a one-step evaluation on an unseen seed"):
        mf.ratio_bars_figure(rep, tmp_path / "bars.png")
    assert list(tmp_path.iterdir()) == []


def test_train_draws_the_three_figures_and_records_one_it_cannot_draw(walk, models, tmp_path):
    """`make train`'s step (`train.draw_model_figures`): every figure from its models, walk and
    report; one the data cannot give is recorded with its reason, not written."""
    rep = report_of({"state_model": models["state_model"]}, seeds=(1,))
    metrics = {"state_models": rep, "physics_models": {}, "paper_networks": None, "meta": {}}
    took = train.draw_model_figures(tmp_path, metrics, models=models, walk=walk, source="synthetic")
    names = [n.split("/")[-1] for n in train.MODEL_FIGURES]
    assert sorted(took) == sorted(names) and all(is_png(tmp_path / n) for n in names)
    assert "figures_skipped" not in metrics and metrics["meta"]["model_figures_s"] == took
    for n in names:
        (tmp_path / n).unlink()
    standing = synthetic_walk(contact=np.ones((1600, 2), dtype=bool))
    train.draw_model_figures(tmp_path, metrics, models=models, walk=standing, source="synthetic")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig_ratio_bars.png"]
    assert set(metrics["figures_skipped"]) == {"fig_touchdown_error.png", "fig_rollout_horizon.png"}
    assert "no touch-down" in metrics["figures_skipped"]["fig_touchdown_error.png"]


def test_train_draws_from_the_first_unseen_walk_else_the_training_data(walk, models):
    class Data(dict):
        meta = {"seed": 0}

    unseen = synthetic_walk(5.0)
    got = train.figure_inputs(models, Data(walk), {"7": unseen, "8": walk})
    assert got["walk"] is unseen and got["source"] == "unseen seed 7" and got["models"] is models
    got = train.figure_inputs(models, Data(walk), {})
    assert got["walk"] == walk and got["source"] == "training seed 0"


def test_bad_data_is_an_error_of_train_not_a_figure_left_out(walk, models, tmp_path):
    metrics = {"state_models": report_of({"state_model": models["state_model"]}, seeds=(1,)), "meta": {}}
    no_contact = {k: v for k, v in walk.items() if k != "contact"}
    with pytest.raises(ValueError, match=r"data lacks arrays \['contact'\]") as info:
        train.draw_model_figures(tmp_path, metrics, models=models, walk=no_contact, source="synthetic")
    assert not isinstance(info.value, mf.NoFigure) and "figures_skipped" not in metrics
    assert issubclass(mf.NoFigure, ValueError)  # data that cannot give a figure: a ValueError too
