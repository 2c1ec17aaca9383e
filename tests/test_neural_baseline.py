"""The neural simulator's judgement beside its baselines: the causal state model run in closed loop
like the neural simulator (`bipedsym.learn.state_model_loop`), and re-judging a saved model without
training it again (`bipedsym neural --judge-only`)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

import bipedsym as bs
from bipedsym.cli import main
from bipedsym.control.walking import WalkGains
from bipedsym.learn import neural_sim as ns
from bipedsym.learn.state_model import StateModel
from bipedsym.learn.state_model_loop import StateModelDynamics, ground_forces, implausible
from bipedsym.model.ops import NumpyOps
from bipedsym.pipeline.dataset import DatasetSettings, WalkSetup
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT, initial_contact
from bipedsym.sim.vector_field import joint_moments

P, CP = bs.Params(), ContactParams()
ROOT = Path(__file__).resolve().parents[1]
CAUSAL, IN_INTERVAL = ROOT / "results" / "state_model_causal", ROOT / "results" / "state_model"


@pytest.fixture(scope="module")
def causal():
    return StateModel.load(CAUSAL)


def _walk(model, seed=5000, duration=1.0, p=P):
    setup = WalkSetup(DatasetSettings(seed=seed, amplitude=0.02, duration=duration), p, CP)
    traj = bs.simulate(p, setup.terrain, setup.controller, setup.q0, setup.qd0, duration, contact=CP,
                       dynamics=StateModelDynamics(model))
    return traj, setup


def _windows(terrain, q):
    tips = bs.model.foot_positions(q, P)
    return np.concatenate([terrain.window(tips[0]).ravel(), terrain.window(tips[2]).ravel()])


def test_the_causal_state_model_walks_in_the_loop_on_its_own_state_and_the_laws_forces(causal):
    """A second's walk from the standing start: a whole trajectory that ends in a fall, an implausible
    state, or lasts the second; every sample is the model's step on the run's own rows (the recorded
    history started at rest), its F the trapezoid of the ground law at the sample's ends, its M that
    of the command's PD law."""
    traj, setup = _walk(causal)
    n = len(traj)
    assert 2 < n <= 200 and (traj.outcome == "ok") == (n == 200)
    assert traj.outcome in ("ok", "fell", "diverged"), traj.outcome
    if traj.outcome == "diverged":
        assert "implausible" in traj.outcome.message or "non-finite" in traj.outcome.message
    assert traj.settings["dynamics"]["name"] == "causal_state_model"
    np.testing.assert_allclose(traj.t, SAMPLE_DT * np.arange(1, n + 1), rtol=1e-12)
    for a in (traj.q, traj.qd, traj.M, traj.F, traj.command):
        assert a.shape[0] == n and np.isfinite(a).all()
    # the run's rows, the start and its history first (q' at rest, the first command's PD moment,
    # the ground law's force at the start), replayed through the model's own one-step prediction
    x = np.c_[np.r_[setup.q0[None], traj.q], np.r_[setup.qd0[None], traj.qd]]
    contact = np.zeros((n + 1, 6))
    contact[0] = initial_contact(P, setup.terrain, setup.q0, setup.qd0, CP)
    contact[1:, [0, 3]] = traj.contact
    contact[1:, [1, 2]], contact[1:, [4, 5]] = traj.anchor[:, 0], traj.anchor[:, 1]
    M0 = joint_moments(NumpyOps, traj.command[0], setup.q0, setup.qd0)
    F0 = ground_forces(x[0], contact[0], _windows(setup.terrain, setup.q0), P.as_array(), list(CP.as_array()))
    assert not F0.any()  # start_state's tips are 1 mm above the ground
    data = {"t": SAMPLE_DT * np.arange(n + 1), "q": x[:, :7], "qd": x[:, 7:], "M": np.r_[M0[None], traj.M],
            "F": np.r_[F0[None], traj.F], "command": np.r_[traj.command[:1], traj.command],
            "terrain": setup.terrain.points}
    pred = causal.predict_state(data)
    scale = np.abs(x).max(axis=0) + 1.0
    assert np.all(np.abs(pred[2:] - x[2:]) <= 1e-9 * scale)  # rows 2.. : the lags reach the start row
    for k in range(1, n + 1):
        u, w = traj.command[k - 1], _windows(setup.terrain, x[k - 1, :7])
        M = (joint_moments(NumpyOps, u, x[k - 1, :7], x[k - 1, 7:]) + joint_moments(NumpyOps, u, x[k, :7],
                                                                                   x[k, 7:])) / 2
        F = (ground_forces(x[k - 1], contact[k - 1], w, P.as_array(), list(CP.as_array()))
             + ground_forces(x[k], contact[k], w, P.as_array(), list(CP.as_array()))) / 2
        np.testing.assert_allclose(traj.M[k - 1], M, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(traj.F[k - 1], F, rtol=1e-12, atol=1e-9)


def test_the_causal_closed_loop_gives_the_same_bits_twice(causal):
    a, _ = _walk(causal, seed=5001, duration=0.5)
    b, _ = _walk(causal, seed=5001, duration=0.5)
    assert len(a) == len(b) and a.outcome == b.outcome and a.outcome.message == b.outcome.message
    for name in ("q", "qd", "M", "F", "command"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_the_causal_closed_loop_refuses_what_it_cannot_run(causal, tmp_path):
    with pytest.raises(ValueError, match=r"causal model.*results/state_model_causal"):
        StateModelDynamics(StateModel.load(IN_INTERVAL))  # takes M[k], F[k]
    with pytest.raises(ValueError, match="must be a fitted state model"):
        StateModelDynamics(StateModel("causal"))
    with pytest.raises(ValueError, match="must be a fitted state model"):
        StateModelDynamics("results/state_model_causal")
    with pytest.raises(ValueError, match="name == ''"):
        StateModelDynamics(causal, name="")
    with pytest.raises(ValueError, match=r"trained on other params \(m0 30.0\); this run has m0 35.0"):
        _walk(causal, duration=0.1, p=P.replace(m0=35.0))
    with pytest.raises(ValueError, match="sample_dt == 0.01 s"):
        StateModelDynamics(causal).compiled_dynamics(0.01)
    from bipedsym.pipeline import neural

    with pytest.raises(FileNotFoundError, match="no StateModel at"):
        neural.causal_baseline(tmp_path / "none")
    with pytest.raises(ValueError, match="state_model.*causal model"):
        neural.causal_baseline(IN_INTERVAL)


def test_implausible_states_are_named():
    ground = np.array([[-5.0, 0.0], [5.0, 0.0]])
    q, _ = bs.model.standing_state(P)
    x = np.r_[q, np.zeros(7)]
    assert implausible(x, ground, P.as_array()) == ""
    high = x.copy()
    high[1] = 1.1 * (P.l1 + P.l2 + P.r0) + 0.01
    assert "torso centre" in implausible(high, ground, P.as_array())
    bent = x.copy()
    bent[6] = 3.2
    assert implausible(bent, ground, P.as_array()).startswith("gamma_R == 3.2 rad")


def _saved_model(folder: Path, eval_seeds=(5000,)) -> dict:
    """A tiny neural simulator (an untrained network whose steps barely move the state) saved with the
    record a trained one carries, and the settings it was "trained" with."""
    from bipedsym.pipeline.neural_settings import NeuralSettings

    rng = np.random.default_rng(3)
    sizes = (ns.N_IN, 8, ns.N_OUT)
    weights = tuple((rng.standard_normal((a, b)) / np.sqrt(a), np.zeros(b)) for a, b in zip(sizes[:-1], sizes[1:],
                                                                                           strict=True))
    network = ns.Network(weights, np.zeros(ns.N_IN), np.ones(ns.N_IN), np.zeros(ns.N_OUT), np.full(ns.N_OUT, 1e-5))
    settings = NeuralSettings(train_seeds=(7777,), validation_seeds=(900,), eval_seeds=eval_seeds, eval_duration=0.2,
                              touchdown_seeds=0)
    meta = {"version": bs.__version__, "settings": settings.as_dict(), "params": P.as_dict(),
            "contact": CP.as_dict(), "training": {"kept_fit": 0, "rows": 123}}
    ns.NeuralSimulator(network, SAMPLE_DT, meta).save(folder)
    return meta


def test_judge_only_rewrites_the_judgement_and_keeps_the_model_files_byte_for_byte(tmp_path, capsys):
    """`bipedsym neural --judge-only`: the saved model judged again (with the causal state model as a
    baseline) without training; OUT.json, OUT.md and the figure rewritten, the model folder's files
    the same bytes; the previous judgement's training record kept where it is this model's."""
    pytest.importorskip("matplotlib")
    out = tmp_path / "neural_sim"
    _saved_model(out)
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    (tmp_path / "neural_sim.json").write_text(json.dumps({"training": {"kept_fit": 0, "rows": 123, "rounds": [1]}}))
    code = main(["neural", "--out", str(out), "--judge-only", "--eval-seeds", "5000,5001",
                 "--causal-model", str(CAUSAL)])
    assert code == 0
    assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    saved = json.loads((tmp_path / "neural_sim.json").read_text())
    assert saved["judged_only"] is True and saved["training"] == {"kept_fit": 0, "rows": 123, "rounds": [1]}
    assert saved["settings"]["eval_seeds"] == [5000, 5001] and saved["settings"]["train_seeds"] == [7777]
    ev = saved["evaluation"]
    assert [r["seed"] for r in ev["per_seed"]] == [5000, 5001]
    for row in ev["per_seed"]:
        w = row["causal_state_model"]
        assert 0 < w["samples"] <= 40 and w["walked_s"] == pytest.approx(w["samples"] * SAMPLE_DT)
        assert w["outcome"] in ("ok", "fell", "diverged")
    c = ev["summary"]["causal_state_model"]
    assert "causal_state_model_walked" not in ev["summary"]  # its count once: c["walked"]
    assert c["seeds"] == 2 and c["folder"] == str(CAUSAL) and sum(c["ended"].values()) == 2
    assert c["walked"] == sum(r["causal_state_model"]["walked_s"] >= 0.2 - SAMPLE_DT / 2 for r in ev["per_seed"])
    md = (tmp_path / "neural_sim.md").read_text()
    assert "- the causal state model (" in md and f"on {c['walked']} of 2 seeds" in md
    assert md in capsys.readouterr().out
    assert (tmp_path / "figures" / "neural_walk.png").read_bytes()[:4] == b"\x89PNG"


def test_judge_only_refuses_a_folder_without_a_model_and_dry_runs_write_nothing(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["neural", "--out", str(empty), "--judge-only"]) == 2
    assert f"--out {str(empty)!r} holds no neural simulator (no neural_sim.json)" in capsys.readouterr().err
    from bipedsym.pipeline import neural

    with pytest.raises(FileNotFoundError, match=f"no neural simulator at {str(empty)!r}"):
        neural.judge(empty)
    out = tmp_path / "neural_sim"
    _saved_model(out)
    assert main(["neural", "--out", str(out), "--judge-only", "--causal-model", str(IN_INTERVAL)]) == 2
    assert "--causal-model" in capsys.readouterr().err
    assert main(["neural", "--out", str(out), "--judge-only", "--dry-run"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "neural_sim"]
    with pytest.raises(ValueError, match="eval_seeds and train_seeds share"):
        neural.judge(out, neural_settings(eval_seeds=(7777,), touchdown_seeds=0))


def neural_settings(**kw):
    from bipedsym.pipeline.neural_settings import NeuralSettings

    return NeuralSettings(**kw)


def test_an_error_inside_the_models_step_names_its_cause_and_chains_from_it(causal):
    """C cannot unwind a Python exception: the step keeps it, the loop ends, and the run's error names
    it (type and message) and is raised from it."""
    broken = copy.copy(causal)

    def step(*_):
        raise ZeroDivisionError("the real cause")

    broken.step = step
    with pytest.raises(RuntimeError, match=r"at sample 0: the state model's step failed \(ZeroDivisionError: the "
                                           r"real cause\)") as info:
        _walk(broken, duration=0.1)
    assert isinstance(info.value.__cause__, ZeroDivisionError) and str(info.value.__cause__) == "the real cause"


def _config(tmp_path, text: str) -> str:
    path = tmp_path / "settings.toml"
    path.write_text(text)
    return str(path)


def test_a_causal_model_of_another_body_is_refused_before_training_naming_the_remedy(causal, tmp_path, capsys):
    from bipedsym.pipeline import neural

    heavy = _config(tmp_path, "[params]\nm0 = 35.0\n")
    # training (not --judge-only) is refused up front: a dry run stops at the same checks
    assert main(["neural", "--out", str(tmp_path / "nn"), "--causal-model", str(CAUSAL), "--config", heavy,
                 "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "trained on other params (m0 30.0); this judgement has m0 35.0" in err
    assert "`make train` (`bipedsym train`" in err and "not by `bipedsym neural`" in err
    assert not (tmp_path / "nn").exists()
    with pytest.raises(ValueError, match=r"trained on other params \(m0 30.0\)"):
        neural.causal_baseline(CAUSAL, p=P.replace(m0=35.0))
    assert neural.causal_baseline(CAUSAL, p=P, cp=CP) is not None


def test_judge_only_refuses_training_options_and_dry_runs_the_settings_it_judges_with(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "neural_sim"
    _saved_model(out)
    assert main(["neural", "--out", str(out), "--judge-only", "--epochs", "3", "--rounds", "1", "--seed", "9",
                 "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert "--seed, --rounds, --epochs would be ignored" in err and err.count("\n") == 1
    assert main(["neural", "--out", str(out), "--judge-only", "--epochs", "3"]) == 2
    assert "--epochs would be ignored: leave it out" in capsys.readouterr().err
    # the dry run prints the model's own training settings, the judgement's from the options
    assert main(["neural", "--out", str(out), "--judge-only", "--eval-seeds", "5000,5001", "--dry-run"]) == 0
    printed = config_sections(capsys.readouterr().out)["neural"]
    assert printed.train_seeds == (7777,) and printed.validation_seeds == (900,)
    judged = neural_settings()  # the judgement's settings in effect: the defaults, the seeds given
    assert printed.eval_seeds == (5000, 5001) and printed.eval_duration == judged.eval_duration
    assert printed.touchdown_seeds == judged.touchdown_seeds
    assert sorted(p.name for p in tmp_path.iterdir()) == ["neural_sim"]


def config_sections(text: str) -> dict:
    """The sections of a dry run's TOML (its comment lines included), validated."""
    from bipedsym import config

    return config.parse(text, "the dry run's output")


def test_neural_falls_walks_the_judgements_body_and_ground_and_names_a_missing_file(tmp_path, capsys):
    from scripts import neural_falls

    assert neural_falls.main(["--judgement", str(tmp_path / "none.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"neural_falls: --judgement {tmp_path / 'none.json'}: No such file") and err.count("\n") == 1
    path = tmp_path / "judgement.json"
    path.write_text(json.dumps({"evaluation": {}}))
    assert neural_falls.main(["--judgement", str(path)]) == 2
    assert "is not a neural simulator's judgement (KeyError('params'))" in capsys.readouterr().err
    heavy, slippery = P.replace(m0=35.0), CP.replace(mu_s=0.8)
    path.write_text(json.dumps({"params": heavy.as_dict(), "contact": slippery.as_dict(), "evaluation": {
        "amplitude_m": 0.02, "duration_s": 60.0, "summary": {"neural_ended_early": []}}}))
    _, _, p, cp, gains = neural_falls._inputs(str(ROOT / "results" / "neural_sim"), str(path))
    assert (p, cp, gains) == (heavy, slippery, WalkGains())
    assert neural_falls.main(["--judgement", str(path)]) == 0  # no falls: nothing forked
