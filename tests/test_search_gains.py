"""scripts/search_gains.py, the walking controller's CMA-ES gain search, on a tiny budget."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bipedsym.control.walking import WalkGains
from scripts import search_gains

pytest.importorskip("cma")


def test_gain_search_records_the_best_gains_and_its_settings(tmp_path, capsys):
    out = tmp_path / "gains.json"
    search_gains.main(["--seeds", "1000-1001", "--duration", "0.5", "--minutes", "0.02", "--threads", "1",
                       "--out", str(out)])
    printed = capsys.readouterr().out
    assert printed.startswith("start") and "done" in printed
    record = json.loads(out.read_text())
    found = WalkGains.from_mapping(record["gains"])  # the best so far, loadable as gains
    assert all(getattr(found, k) == getattr(WalkGains(), k) for k in search_gains.FIXED)  # never searched
    assert record["settings"]["seeds"] == "1000-1001" and record["settings"]["start"] == WalkGains().as_dict()
    terms = record["best"]
    named = ("time_lost", "fell", "knee", "hip", "alpha", "y0", "speed", "shake")
    parts = sum(v for k, v in terms.items() if k in named)
    assert terms["cost"] == pytest.approx(parts)


def test_cost_charges_falls_and_each_posture_excess_in_its_tolerance():
    upright = np.array([1.29, 0.05, 0.2, 0.25, 0.9, 0.01])  # y0, |alpha|, hip, knee, speed, shake: inside each
    assert search_gains.cost(np.ones(4), upright, 0.9)["cost"] == 0.0
    fell = search_gains.cost(np.array([1.0, 1.0, 0.5, 1.0]), upright, 0.9)
    assert fell["time_lost"] == pytest.approx(search_gains.W_TIME * 0.125)
    assert fell["fell"] == pytest.approx(search_gains.W_FELL * 0.25)
    crouched = upright.copy()
    crouched[3] = search_gains.POSTURE["knee"] + 2 * search_gains.TOLERANCE["knee"]
    assert search_gains.cost(np.ones(4), crouched, 0.9)["knee"] == pytest.approx(2.0)
    shaking = upright.copy()
    shaking[5] = search_gains.POSTURE["shake"] + 3 * search_gains.TOLERANCE["shake"]
    assert search_gains.cost(np.ones(4), shaking, 0.9)["shake"] == pytest.approx(3.0)


def test_candidate_outside_the_rules_of_the_gains_is_none():
    names = [n for n in WalkGains.names() if n not in search_gains.FIXED]
    start = WalkGains().as_dict()
    assert search_gains.candidate(np.zeros(len(names)), start, names, 0.25) == WalkGains()
    x = np.zeros(len(names))
    x[names.index("t_min")] = 10.0  # t_min x e^2.5 > t_max
    assert search_gains.candidate(x, start, names, 0.25) is None


def test_the_predictability_charge_is_the_physics_alpha_ratio_below_its_bound(tmp_path):
    out = tmp_path / "gains.json"
    search_gains.main(["--seeds", "1000-1001", "--duration", "0.5", "--minutes", "0.0", "--threads", "1",
                       "--predictable", "30", "--out", str(out)])
    record = json.loads(out.read_text())
    terms = record["best"]  # the start, the defaults: the crouched gait, whose ratio is about 25
    assert 10.0 < terms["alpha_ratio"] < 30.0
    assert terms["predictable"] == pytest.approx((30.0 - terms["alpha_ratio"]) / search_gains.PREDICTABLE_TOLERANCE)
    named = ("time_lost", "fell", "knee", "hip", "alpha", "y0", "speed", "shake", "predictable")
    assert terms["cost"] == pytest.approx(sum(v for k, v in terms.items() if k in named))
    assert record["settings"]["predictable"] == 30.0 and "version" in record
