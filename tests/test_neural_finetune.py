"""bipedsym.pipeline.neural_finetune and scripts/neural_finetune.py: the neural simulator fine-tuned on a walk of
a robot with a heavier torso, on a tiny walk and one epoch."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import bipedsym as bs
from bipedsym import _io
from bipedsym.control.walking import WalkGains, WalkingController, start_state
from bipedsym.learn.neural_sim import MANIFEST, NeuralSimulator
from bipedsym.pipeline import neural_finetune as nf
from scripts import neural_finetune as script

pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "results" / "neural_sim"
#: A tiny study: a 1 s walk and 50 relabelled states, one epoch, one check seed of 1 s.
TINY = dict(walk_duration=1.0, noise_rows=50, epochs=1, batch=64, check_seeds=(8100,), duration=1.0, threads=1)


def _quiet(_):
    pass


@pytest.fixture(scope="module")
def base():
    return bs.load_surrogate(MODEL)


@pytest.fixture(scope="module")
def heavy(base):
    p = bs.Params.from_mapping(base.trained_on()["params"])
    return p.replace(m0=1.2 * p.m0)


@pytest.fixture(scope="module")
def rows(heavy):
    rows, origin = nf.finetune_rows(heavy, nf.FinetuneSettings(**TINY), bs.ContactParams())
    return rows, origin


def _tune(base, rows, p, **kw):
    return nf.fine_tune(base, rows[0], p, epochs=kw.pop("epochs", 1), learning_rate=kw.pop("learning_rate", 2e-4),
                        batch=64, base_folder=MODEL, origin=rows[1], log=_quiet, **kw)


@pytest.fixture(scope="module")
def tuned(base, rows, heavy):
    return _tune(base, rows, heavy)


def _folder_bytes(folder: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(folder.iterdir()) if f.is_file()}


def _walk(model, p, duration=0.2):
    terrain = bs.Terrain.rough(8100, amplitude=0.02)
    q0, qd0 = start_state(p, terrain)
    return bs.simulate(p, terrain, WalkingController(p, terrain, WalkGains(speed=0.8)), q0, qd0, duration,
                       dynamics=model)


def test_the_rows_are_the_changed_robots_walk_and_its_relabelled_states(rows, heavy):
    data, origin = rows
    assert origin["walk_seeds"] == [8000] and origin["walk_duration_s"] == 1.0 and origin["gains"] == {"speed": 0.8}
    assert origin["walk_rows"] == 200 and origin["noise_rows"] == 50  # 1 s of 5 ms samples, then 50 perturbed
    assert len(data["x"]) == 250 and all(np.isfinite(a).all() for a in data.values())
    assert origin["walked_s"] == [pytest.approx(1.0)]


def test_the_tuned_model_records_the_new_body_and_where_it_came_from(tuned, base, heavy, rows, tmp_path):
    assert tuned.trained_on()["params"] == heavy.as_dict() and heavy.m0 == pytest.approx(36.0)
    assert tuned.trained_on()["contact"] == base.trained_on()["contact"]
    ft = tuned.meta["fine_tuned"]
    assert ft["base"]["manifest_sha256"] == _io.file_sha256(MODEL / MANIFEST)
    assert ft["base"]["network_sha256"] == base.network.digest() != tuned.network.digest()
    assert ft["base"]["params"] == base.trained_on()["params"]
    assert (ft["epochs"], ft["learning_rate"], ft["batch"], ft["seed"], ft["rows"]) == (1, 2e-4, 64, 0, 250)
    assert ft["walk_seeds"] == [8000] and ft["walk_duration_s"] == 1.0
    assert tuned.meta["settings"] == base.meta["settings"]  # the seeds its making saw stay on record
    assert tuned.network.sizes == base.network.sizes
    for name in ("z_mean", "z_scale", "y_mean", "y_scale"):  # the base's normalisation: its weights' meaning
        assert np.array_equal(getattr(tuned.network, name), getattr(base.network, name))
    assert np.all(tuned.network.z_low <= base.network.z_low) and np.all(tuned.network.z_high >= base.network.z_high)
    tuned.save(tmp_path / "t")
    back = NeuralSimulator.load(tmp_path / "t")
    assert back.network.digest() == tuned.network.digest() and back.trained_on() == tuned.trained_on()
    assert back.meta["fine_tuned"]["base"]["manifest_sha256"] == ft["base"]["manifest_sha256"]


def test_the_tuned_model_walks_the_new_body_and_refuses_others_by_name(tuned, base, heavy):
    walk = _walk(tuned, heavy)
    assert len(walk) == 40 and np.isfinite(walk.q).all()
    assert walk.settings["dynamics"]["network_sha256"] == tuned.network.digest()
    third = heavy.replace(m0=40.0)
    with pytest.raises(ValueError, match=r"trained on other params \(m0 36\.0\); this run has m0 40\.0"):
        _walk(tuned, third)
    original = bs.Params.from_mapping(base.trained_on()["params"])
    with pytest.raises(ValueError, match=r"m0 36\.0\); this run has m0 30\.0"):
        _walk(tuned, original)
    with pytest.raises(ValueError, match=r"m0 30\.0\); this run has m0 36\.0"):  # the base refuses the new body
        _walk(base, heavy)


def test_the_override_is_the_base_network_told_the_new_body(base, heavy):
    told = nf.as_if_trained_on(base, heavy)
    assert told.network is base.network and told.trained_on()["params"] == heavy.as_dict()
    assert told.meta["assumed_body"]["learned"] == base.trained_on()["params"]
    assert base.trained_on()["params"]["m0"] == 30.0  # the base's own record untouched
    assert len(_walk(told, heavy)) == 40


def test_fine_tuning_leaves_the_base_model_as_it_was(base, rows, heavy):
    files = _folder_bytes(MODEL)
    arrays = [a.tobytes() for W, b in base.network.weights for a in (W, b)]
    meta = json.dumps(base.meta, sort_keys=True)
    _tune(base, rows, heavy)
    assert [a.tobytes() for W, b in base.network.weights for a in (W, b)] == arrays
    assert json.dumps(base.meta, sort_keys=True) == meta
    assert _folder_bytes(MODEL) == files


def test_the_same_seed_gives_the_same_bits(base, rows, heavy, tuned):
    assert _tune(base, rows, heavy).network.digest() == tuned.network.digest()
    assert _tune(base, rows, heavy, seed=1).network.digest() != tuned.network.digest()


def test_bad_input_is_refused_by_name_before_any_work(base, rows, heavy):
    data, _ = rows
    original = bs.Params.from_mapping(base.trained_on()["params"])
    with pytest.raises(ValueError, match="epochs == 0, must be an integer >= 1"):
        _tune(base, rows, heavy, epochs=0)
    with pytest.raises(ValueError, match="learning_rate == nan"):
        _tune(base, rows, heavy, learning_rate=math.nan)
    with pytest.raises(ValueError, match="the base model's own body"):
        _tune(base, rows, original)
    bad = {k: v.copy() for k, v in data.items()}
    bad["x"][3, 5] = np.nan
    with pytest.raises(ValueError, match=r"rows\['x'\] holds non-finite values in 1 rows \(the first: row 3"):
        nf.fine_tune(base, bad, heavy, epochs=1, log=_quiet)
    with pytest.raises(ValueError, match=r"rows lack \['F'\]"):
        nf.fine_tune(base, {k: v for k, v in data.items() if k != "F"}, heavy, epochs=1, log=_quiet)
    with pytest.raises(ValueError, match=r"FinetuneSettings.m0_factor == 1.0"):
        nf.FinetuneSettings(m0_factor=1.0)
    with pytest.raises(ValueError, match="FinetuneSettings.m0_factor"):
        nf.FinetuneSettings(m0_factor=math.nan)
    with pytest.raises(ValueError, match=r"check_seeds and walk_seeds share \[8000\]"):
        nf.FinetuneSettings(check_seeds=(8000, 8001))
    with pytest.raises(ValueError, match=r"check_seeds and the model's eval_seeds share \[5000\]"):
        nf.refuse_model_seeds(nf.FinetuneSettings(check_seeds=(5000,)), base)


def test_a_tiny_study_writes_the_model_and_its_judgement_as_one_set(base, tmp_path):
    tuned, result = nf.run(base, nf.FinetuneSettings(**TINY), folder=MODEL, log=_quiet)
    assert result["format"] == nf.FORMAT and result["params"]["m0"] == pytest.approx(36.0)
    assert result["refusals"]["base_on_changed_robot"] is not None
    assert result["refusals"]["fine_tuned_on_changed_robot"] is None
    assert "m0 36.0" in result["refusals"]["fine_tuned_on_original_robot"]
    assert [name for name, _ in nf.SETTINGS] == list(result["summary"])
    (row,) = result["per_seed"]
    assert row["seed"] == 8100 and set(row["difference"]) == {"base_as_unchanged", "fine_tuned", "original_physics"}
    written = nf.write(tmp_path / "f", tuned, result)
    assert [p.name for p in written] == ["f", "f.md", "f.json"]
    back = _io.loads((tmp_path / "f.json").read_bytes())
    assert back["tuned_manifest_sha256"] == _io.file_sha256(tmp_path / "f" / MANIFEST)
    assert NeuralSimulator.load(tmp_path / "f").network.digest() == back["tuned_network_sha256"]
    assert (tmp_path / "f.md").read_text() == nf.markdown(back)


def test_the_script_refuses_seeds_the_model_has_seen_by_name(capsys, tmp_path):
    assert script.main(["--check-seeds", "900-901", "--out", str(tmp_path / "f")]) == 2
    assert "the model's validation_seeds share [900, 901]" in capsys.readouterr().err
    assert script.main(["--epochs", "0", "--out", str(tmp_path / "f")]) == 2
    assert "FinetuneSettings.epochs" in capsys.readouterr().err
    assert script.main(["--out", str(MODEL)]) == 2
    assert "is the base model's folder" in capsys.readouterr().err
    assert not (tmp_path / "f").exists()


def test_the_committed_result_is_its_json_rendered_with_its_model_and_the_docs_include_it():
    numbers = _io.loads((ROOT / "results" / "neural_finetune.json").read_bytes())
    assert numbers["format"] == nf.FORMAT
    assert (ROOT / "results" / "neural_finetune.md").read_text() == nf.markdown(numbers)
    folder = ROOT / "results" / "neural_finetune"
    assert _io.file_sha256(folder / MANIFEST) == numbers["tuned_manifest_sha256"]
    assert NeuralSimulator.load(folder).network.digest() == numbers["tuned_network_sha256"]
    assert '--8<-- "results/neural_finetune.md' in (ROOT / "docs" / "neural-simulator.md").read_text()
