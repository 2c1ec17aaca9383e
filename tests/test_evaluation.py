"""`evaluate` on synthetic series whose RMSE, MAE and baseline errors are known in closed form."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest

from bipedsym.learn import evaluation
from bipedsym.learn.evaluation import (
    COORDINATES,
    WINDOWS,
    Input,
    describe_inputs,
    evaluate,
    evaluate_model,
    linear_extrapolation,
    persistence,
    ratio_table,
    walk_arrays,
)

DT = 0.005


def ramp_and_parabola(n=12000):
    """t = (k + 1) dt; column j: q_j = c_j t (a ramp) for even j, c_j t^2 (a parabola) for odd j."""
    t = (np.arange(n) + 1) * DT
    c = np.arange(1, 8, dtype=float)
    q = np.where(np.arange(7) % 2 == 0, c * t[:, None], c * t[:, None] ** 2)
    return t, q, c


def test_doctest():
    assert doctest.testmod(evaluation).failed == 0


def test_baselines_by_hand():
    q = np.array([[1.0], [2.0], [4.0], [8.0]])
    assert np.isnan(persistence(q)[0, 0]) and persistence(q)[1:, 0].tolist() == [1.0, 2.0, 4.0]
    lin = linear_extrapolation(q)
    assert np.isnan(lin[:2]).all() and lin[2:, 0].tolist() == [3.0, 6.0]


def test_known_errors_and_ratios():
    t, q, c = ramp_and_parabola()
    err = np.where(np.arange(len(t)) % 2 == 0, 1e-6, -1e-6)[:, None] * np.ones(7)  # |e| = 1e-6 everywhere
    r = evaluate(q, q + err, {"t": t, "q": q})
    assert set(r["windows"]) == set(WINDOWS) and r["baselines"] == ["persistence", "linear_extrapolation"]
    for name, (lo, hi) in WINDOWS.items():
        w = r["windows"][name]
        n_expected = int(round((hi - lo) / DT)) - (2 if lo == 0 else 0)  # rows 0, 1 have no q[k-2]
        assert w["n"] == n_expected, (name, w["n"])
        for j, cname in enumerate(COORDINATES):
            cs = w["coordinates"][cname]
            assert cs["RMSE"] == pytest.approx(1e-6) and cs["MAE"] == pytest.approx(1e-6)
            # Persistence misses a ramp by c dt; linear extrapolation is exact on a ramp and misses a
            # parabola c t^2 by its second difference, 2 c dt^2.
            k = np.flatnonzero(evaluation.window_rows(t, lo, hi) & (np.arange(len(t)) >= 2))
            if j % 2 == 0:
                assert cs["baselines"]["persistence"]["RMSE"] == pytest.approx(c[j] * DT)
                assert cs["baselines"]["linear_extrapolation"]["RMSE"] == pytest.approx(0.0, abs=1e-9)
            else:
                pers = c[j] * (t[k] ** 2 - t[k - 1] ** 2)
                assert cs["baselines"]["persistence"]["RMSE"] == pytest.approx(np.sqrt(np.mean(pers**2)))
                assert cs["baselines"]["persistence"]["MAE"] == pytest.approx(np.mean(np.abs(pers)))
                assert cs["baselines"]["linear_extrapolation"]["RMSE"] == pytest.approx(2 * c[j] * DT**2, rel=1e-6)
                assert cs["ratio"]["linear_extrapolation"] == pytest.approx(2 * c[j] * DT**2 / 1e-6, rel=1e-6)
            assert cs["ratio"]["persistence"] == pytest.approx(cs["baselines"]["persistence"]["RMSE"] / 1e-6)


def test_window_boundaries_follow_t():
    t, q, _ = ramp_and_parabola(n=4000)  # t = 0.005 .. 20.0
    r = evaluate(q, q, {"t": t}, windows={"paper": (0.0, 20.0), "tail": (19.0, 20.0), "none": (30.0, 40.0)})
    assert r["windows"]["paper"]["n"] == 3998  # rows 2..3999: the baselines need k-2
    assert r["windows"]["tail"]["n"] == 200  # t = 19.005 .. 20.0
    assert r["windows"]["none"]["n"] == 0 and r["windows"]["none"]["coordinates"]["alpha"]["RMSE"] is None
    assert r["windows"]["paper"]["coordinates"]["alpha"]["ratio"]["persistence"] == math.inf


def test_nan_predictions_are_left_out_for_model_and_baselines_alike():
    t, q, _ = ramp_and_parabola(n=1000)
    p = q + 1e-3
    p[:500, 3] = np.nan  # the model has no prediction for these rows of beta_L
    r = evaluate(q, p, {"t": t}, windows={"all": (0.0, 5.0)})
    cs = r["windows"]["all"]["coordinates"]
    assert cs["beta_L"]["n"] == 500 and cs["alpha"]["n"] == 998
    k = np.arange(500, 1000)
    assert cs["beta_L"]["baselines"]["persistence"]["RMSE"] == pytest.approx(
        np.sqrt(np.mean((q[k, 3] - q[k - 1, 3]) ** 2)))


def test_baselines_as_a_mapping():
    t, q, _ = ramp_and_parabola(n=100)
    r = evaluate(q, q + 1e-3, {"t": t}, baselines={"zero": np.zeros_like(q)}, windows={"all": (0.0, 1.0)})
    assert r["baselines"] == ["zero"]
    cs = r["windows"]["all"]["coordinates"]["x0"]
    assert cs["baselines"]["zero"]["RMSE"] == pytest.approx(np.sqrt(np.mean(q[:, 0] ** 2)))


def test_inputs_are_labelled_causal_or_in_interval():
    inputs = [Input("q", "alpha", 1), Input("qd", "alpha_dot", 1), Input("M", "M_L1", 0), Input("F", "F_Ly", 1)]
    d = describe_inputs(inputs)
    assert d["causal"] is False and d["in_interval"] == ["M_L1[k]"]
    assert [i["causal"] for i in d["inputs"]] == [True, True, False, True]
    assert describe_inputs(inputs[:2] + inputs[3:])["causal"] is True
    assert Input.from_dict(inputs[2].as_dict()) == inputs[2]
    t, q, _ = ramp_and_parabola(n=100)
    r = evaluate(q, q, {"t": t}, inputs=inputs)
    assert r["causal"] is False and r["inputs"][2]["label"] == "M_L1[k]"


class _Persistence:
    inputs = (Input("q", "x0", 1),)

    def predict(self, data):
        return persistence(np.asarray(data["q"]))


def test_evaluate_model_of_persistence_scores_one():
    t, q, _ = ramp_and_parabola(n=2000)
    r = evaluate_model(_Persistence(), {"t": t, "q": q}, windows={"all": (0.0, 10.0)})
    assert r["causal"] is True
    assert r["windows"]["all"]["coordinates"]["y0"]["ratio"]["persistence"] == pytest.approx(1.0)
    table = ratio_table(r, "all")
    assert "1.0×" in table and "x0" not in table.splitlines()[2]


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"input": ("q", "theta", 1)}, "column"),
    ({"input": ("q", "alpha", 0)}, "target itself"),
    ({"input": ("M", "M_L1", -1)}, "lag"),
    ({"input": ("tau", "M_L1", 1)}, "signal"),
])
def test_bad_inputs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Input(*kwargs["input"])


def test_bad_data_gives_clear_errors():
    t, q, _ = ramp_and_parabola(n=50)
    with pytest.raises(ValueError, match=r"must have shape \(N, 7\)"):
        evaluate(q[:, :6], q[:, :6], {"t": t})
    with pytest.raises(ValueError, match="shape of actual"):
        evaluate(q, q[:-1], {"t": t})
    with pytest.raises(ValueError, match="lacks arrays \\['t'\\]"):
        evaluate(q, q, {"q": q})
    with pytest.raises(ValueError, match="has 49 samples, actual has 50"):
        evaluate(q, q, {"t": t[:-1]})
    p = q.copy()
    p[3, 2] = np.inf
    with pytest.raises(ValueError, match="infinite entry at \\[3, 2\\]"):
        evaluate(q, p, {"t": t})
    a = q.copy()
    a[4, 1] = np.nan
    with pytest.raises(ValueError, match="actual must be finite"):
        evaluate(a, q, {"t": t})
    with pytest.raises(ValueError, match="unknown"):
        evaluate(q, q, {"t": t}, baselines=("mean",))
    with pytest.raises(ValueError, match="lo < hi"):
        evaluate(q, q, {"t": t}, windows={"w": (2.0, 1.0)})


def test_walk_arrays_checks_shapes_and_values():
    n = 10
    data = {"t": np.arange(n) * DT, "q": np.zeros((n, 7)), "qd": np.zeros((n, 7)), "M": np.zeros((n, 4)),
            "F": np.zeros((n, 4)), "contact": np.zeros((n, 2), bool)}
    assert set(walk_arrays(data)) == set(data)
    with pytest.raises(ValueError, match=r"data\['M'\] must have shape \(N, 4\), got \(10, 3\)"):
        walk_arrays({**data, "M": np.zeros((n, 3))})
    with pytest.raises(ValueError, match=r"data\['qd'\] has 9 samples"):
        walk_arrays({**data, "qd": np.zeros((n - 1, 7))})
    bad = data["F"].copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"data\['F'\] must be finite; non-finite entry at \[2, 1\]"):
        walk_arrays({**data, "F": bad})
    with pytest.raises(ValueError, match="lacks arrays"):
        walk_arrays({k: v for k, v in data.items() if k != "contact"})
