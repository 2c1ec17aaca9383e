"""bipedsym.pipeline.neural_design and scripts/neural_design.py: a controller setting chosen in the neural
simulator and checked in the physics, on tiny grids and short walks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import bipedsym as bs
from bipedsym import _io
from bipedsym.pipeline import neural_design as nd
from bipedsym.sim.run import SAMPLE_DT, Trajectory
from scripts import neural_design as script

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "results" / "neural_sim"
#: A tiny search: 2 x 2 candidates, one design and one check seed, 2 s walks measured from 1 s on.
TINY = dict(speeds=(0.8, 0.9), k0s=(0.5, 0.55), design_seeds=(6100,), check_seeds=(7100,), duration=2.0,
            measure_from=1.0, threads=1)


@pytest.fixture(scope="module")
def model():
    return bs.load_surrogate(MODEL)


@pytest.fixture(scope="module")
def tiny(model):
    return nd.design(model, nd.DesignSettings(**TINY), folder=MODEL, log=lambda _: None)


def test_the_result_holds_every_candidate_the_choice_and_the_check_side_by_side(tiny):
    assert tiny["format"] == nd.FORMAT and tiny["version"] == bs.__version__
    assert tiny["model"]["manifest"] == "neural_sim.json"
    assert tiny["model"]["manifest_sha256"] == _io.file_sha256(MODEL / "neural_sim.json")
    grid = [(c["speed"], c["k0"]) for c in tiny["candidates"]]
    assert grid == [(v, k) for v in TINY["speeds"] for k in TINY["k0s"]]  # every candidate, in grid order
    s = nd.DesignSettings(**TINY)
    met = [c for c in tiny["candidates"] if c["score_neural"] is not None]
    if met:  # the choice is the smallest objective among those meeting the constraints
        best = min(met, key=lambda c: c["score_neural"])
        assert tiny["chosen"] == {"speed": best["speed"], "k0": best["k0"]}
        assert set(tiny["check"]) == {"chosen", "base"}
    else:
        assert tiny["chosen"] is None and set(tiny["check"]) == {"base"}
    for c in tiny["candidates"]:
        for dyn in ("neural", "physics"):  # physics_grid is on by default
            m = c[dyn]
            assert m["seeds"] == 1 and 0 <= m["walked"] <= 1
            if m["walked"]:
                assert 0.3 < m["speed"] < 2.0 and 0 < m["cost_of_transport"] < 5 and 0 <= m["pitch_range"] < 1
            assert (c[f"score_{dyn}"] is None) == (nd.score(m, s) is None)
    for entry in tiny["check"].values():
        for dyn in ("neural", "physics"):
            (row,) = entry[dyn]["per_seed"]
            assert row["seed"] == 7100 and row["walked_s"] <= TINY["duration"] + SAMPLE_DT / 2
    assert tiny["ranking"]["candidates"] == 4
    assert tiny["ranking"]["met_in_both"] <= min(tiny["ranking"]["met_in_model"], tiny["ranking"]["met_in_physics"])


def test_the_files_are_the_json_and_its_markdown(tiny, tmp_path):
    md, js = nd.write(tmp_path / "d", tiny)
    assert (md.name, js.name) == ("d.md", "d.json")
    back = _io.loads(js.read_bytes())
    assert md.read_text() == nd.markdown(back)  # the Markdown is the JSON's rendering
    text = md.read_text()
    assert "6100" in text and "7100" in text and "cost of transport" in text


def test_the_committed_result_is_the_rendering_of_its_json_and_the_docs_include_it():
    numbers = _io.loads((ROOT / "results" / "neural_design.json").read_bytes())
    assert numbers["format"] == nd.FORMAT
    assert (ROOT / "results" / "neural_design.md").read_text() == nd.markdown(numbers)
    assert numbers["ranking"] == nd.ranking(numbers["candidates"])  # the ranking is its candidates' (--render)
    assert '--8<-- "results/neural_design.md' in (ROOT / "docs" / "neural-simulator.md").read_text()


def test_the_same_settings_give_the_same_result(model):
    s = nd.DesignSettings(**{**TINY, "physics_grid": False})
    a, b = (nd.design(model, s, log=lambda _: None) for _ in range(2))
    a.pop("seconds"), b.pop("seconds")
    assert _io.json_bytes(_io.json_safe(a)) == _io.json_bytes(_io.json_safe(b))


@pytest.mark.parametrize(("change", "message"), [
    ({"design_seeds": (6100, 1003)}, r"design_seeds and the model's train_seeds share \[1003\]"),
    ({"check_seeds": (5000,)}, r"check_seeds and the model's eval_seeds share \[5000\]"),
    ({"check_seeds": (901, 7100)}, r"check_seeds and the model's validation_seeds share \[901\]"),
])
def test_seeds_the_model_has_seen_are_refused_by_name_before_any_walk(model, change, message):
    with pytest.raises(ValueError, match=message):
        nd.design(model, nd.DesignSettings(**{**TINY, **change}), log=pytest.fail)  # nothing logged: no walk


@pytest.mark.parametrize(("change", "message"), [
    ({"check_seeds": (6100,)}, r"design_seeds and check_seeds share \[6100\]"),
    ({"speeds": (0.8, 0.8)}, r"DesignSettings.speeds == \[0.8, 0.8\] repeats \[0.8\]"),
    ({"k0s": ()}, r"DesignSettings.k0s == \[\], must be a list of numbers"),
    ({"speeds": (-0.1,)}, r"DesignSettings.speeds\[0\] == -0.1, must be >= 0"),
    ({"k0s": (2.5,)}, r"DesignSettings.k0s\[0\] == 2.5, must be >= 0 and <= 2"),
    ({"speeds": tuple(np.linspace(0.5, 1.0, 21)), "k0s": tuple(np.linspace(0.4, 0.7, 21))},
     r"21 x 21 = 441 candidates, more than 400"),
    ({"objective": "speed"}, r"DesignSettings.objective == 'speed'"),
    ({"measure_from": 3.0}, r"DesignSettings.measure_from == 3.0 s, must be < duration == 2.0 s"),
    ({"measure_from": 2.0}, r"DesignSettings.measure_from == 2.0 s, must be < duration == 2.0 s"),
])
def test_bad_settings_are_refused_by_name(change, message):
    with pytest.raises(ValueError, match=message):
        nd.DesignSettings(**{**TINY, **change})


def test_cost_of_transport_is_the_joints_work_over_weight_times_distance():
    """A made-up walk at 1 m/s whose joints do 2 N m x 0.5 rad/s each (4 W in all) for 2 s: from 1 s on,
    the cost of transport is 4 W / (m g x 1 m/s); the pitch range is the torso's from 1 s on."""
    n = 400
    t = (np.arange(n) + 1) * SAMPLE_DT
    q = np.zeros((n, 7))
    q[:, 0] = t  # 1 m/s
    q[:, 2] = np.where(t > 1.0, 0.1 * np.sin(t), 5.0)  # a torso pitch excursion before 1 s is not measured
    qd = np.zeros((n, 7))
    qd[:, 3:] = [0.5, -0.5, 0.5, -0.5]
    M = np.tile([2.0, 2.0, -2.0, -2.0], (n, 1))
    traj = Trajectory(t, q, qd, M, np.zeros((n, 4)), np.zeros((n, 2), bool), qd0=qd[0])
    p = bs.Params()
    w = nd.walk_measures(traj, 7, np.zeros(7), p, duration=2.0, measure_from=1.0)
    assert w["full"] and w["steps"] == 7
    assert w["speed"] == pytest.approx(1.0, rel=1e-12)
    assert w["cost_of_transport"] == pytest.approx(4.0 / p.weight, rel=1e-9)
    kept = t > 1.0 + SAMPLE_DT / 2
    assert w["pitch_range"] == pytest.approx(np.ptp(0.1 * np.sin(t[kept])), rel=1e-12)
    short = nd.walk_measures(Trajectory(t[:100], q[:100], qd[:100], M[:100], np.zeros((100, 4)),
                                        np.zeros((100, 2), bool)), 1, np.zeros(7), p, duration=2.0, measure_from=1.0)
    assert not short["full"] and short["speed"] is None and short["cost_of_transport"] is None


def test_a_candidate_scores_only_when_it_walks_every_seed_at_the_requested_speed():
    s = nd.DesignSettings(**TINY, requested_speed=0.9, speed_tolerance=0.05)
    ok = {"seeds": 2, "walked": 2, "speed": 0.93, "cost_of_transport": 0.6, "pitch_range": 0.1, "steps": 10.0}
    assert nd.score(ok, s) == 0.6
    assert nd.score({**ok, "walked": 1}, s) is None
    assert nd.score({**ok, "speed": 0.96}, s) is None  # 6.7 % too fast
    assert nd.score(ok, s.replace(objective="pitch_range")) == 0.1


def test_the_script_writes_the_pair_and_refuses_a_bad_option(tmp_path, capsys):
    out = tmp_path / "design"
    args = ["--speeds", "0.9", "--k0s", "0.55", "--design-seeds", "6100", "--check-seeds", "7100", "--duration", "1",
            "--measure-from", "0.5", "--threads", "1", "--no-physics-grid", "--out", str(out)]
    assert script.main(args) == 0
    result = json.loads(out.with_name("design.json").read_text())
    assert result["settings"]["physics_grid"] is False and result["ranking"] is None
    assert out.with_name("design.md").read_text() == nd.markdown(result)
    capsys.readouterr()
    assert script.main([*args[:-2], "--check-seeds", "5001", "--out", str(tmp_path / "other")]) == 2
    assert "check_seeds and the model's eval_seeds share [5001]" in capsys.readouterr().err
    assert not (tmp_path / "other.json").exists()


def _candidate(speed, k0, neural, physics):
    """A made-up grid point that walks every seed in both, with its scores (None: not met)."""
    walks = {"seeds": 4, "walked": 4, "shortest_s": 60.0, "speed": 0.88, "cost_of_transport": 0.6, "pitch_range": 0.1}
    return {"speed": speed, "k0": k0, "neural": dict(walks), "physics": dict(walks), "score_neural": neural,
            "score_physics": physics}


def test_the_physics_best_is_over_every_candidate_the_physics_accepts():
    """The model's choice (its best) is the physics' second; the physics' best is not met in the model;
    the best met in both is reported under its own name; ties share their average rank in Spearman's."""
    candidates = [_candidate(0.7, 0.5, None, 0.600), _candidate(0.7, 0.55, 0.61, 0.603),
                  _candidate(0.8, 0.5, 0.61, 0.605), _candidate(0.8, 0.55, 0.62, 0.606),
                  _candidate(0.9, 0.5, 0.63, None)]
    r = nd.ranking(candidates)
    assert r["model_best"] == {"speed": 0.7, "k0": 0.55}  # the first of two equal scores, as design chooses
    assert r["physics_best"] == {"speed": 0.7, "k0": 0.5} and r["physics_best_score"] == 0.600
    assert r["physics_rank_of_model_best"] == 1 and r["model_rank_of_physics_best"] is None
    assert r["model_best_behind_physics_best_pct"] == pytest.approx(0.5, rel=1e-9)
    assert r["physics_best_met_in_both"] == {"speed": 0.7, "k0": 0.55}
    # model 0.61, 0.61, 0.62 against physics 0.603, 0.605, 0.606: ranks (1.5, 1.5, 3) and (1, 2, 3)
    assert r["spearman"] == pytest.approx(np.sqrt(3) / 2, rel=1e-12)
    result = {"ranking": r, "candidates": candidates, "settings": {"objective": "cost_of_transport"}}
    line = nd._best_line(result)
    assert "(speed 0.7, k0 0.55) is the physics' number 2 of the 4 it accepts, 0.50 % behind its best" in line
    assert "the physics' best (speed 0.7, k0 0.5: cost of transport 0.60000" in line
    assert line.endswith("is not accepted by the model.")


def test_seeds_of_the_judgement_beside_the_model_count_as_seen(model, tmp_path):
    folder = tmp_path / "neural_sim"  # its judgement beside it, from a later --judge-only on seed 6100
    (tmp_path / "neural_sim.json").write_text(json.dumps({"evaluation": {"seeds": [6100, 6101]}}))
    assert nd.model_seeds(model, folder)["judgement_seeds"] == (6100, 6101)
    with pytest.raises(ValueError, match=r"design_seeds and the model's judgement_seeds share \[6100\]"):
        nd.design(model, nd.DesignSettings(**TINY), folder=folder, log=pytest.fail)
    (tmp_path / "neural_sim.json").write_text("{}")
    with pytest.raises(ValueError, match="neural_sim.json holds no judgement's seeds"):
        nd.refuse_model_seeds(nd.DesignSettings(**TINY), model, folder)
    assert "judgement_seeds" not in nd.model_seeds(model, tmp_path / "other")


def test_render_without_its_json_is_one_line(tmp_path, capsys):
    assert script.main(["--render", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"neural_design: --render needs the result {tmp_path / 'none.json'}") and err.count("\n") == 1
