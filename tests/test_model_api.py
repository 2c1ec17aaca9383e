"""One API for every model `make train` writes: `load_surrogate` loads each committed folder, and
every model predicts one step ahead, rolls out, names its inputs and exports to CasADi."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from bipedsym import load_surrogate
from bipedsym.learn.rollout_model import MODEL_FOLDERS

RESULTS = Path(__file__).resolve().parents[1] / "results"
FOLDERS = ["models", *MODEL_FOLDERS]


@pytest.fixture(scope="module")
def walk(flat_walk):
    return flat_walk


@pytest.mark.parametrize("folder", FOLDERS)
def test_every_model_folder_loads_and_offers_the_same_api(folder, walk):
    model = load_surrogate(RESULTS / folder)
    pred = model.predict(walk)
    n, lag = len(walk["q"]), model.max_lag
    assert pred.shape == (n, 7)
    assert np.isnan(pred[:lag]).all() and np.isfinite(pred[lag:]).all()
    assert len(model.inputs) > 0 and all(i.lag >= 0 for i in model.inputs)
    start = 50
    one = model.rollout(walk, start, 1)
    np.testing.assert_allclose(one[0], pred[start + 1], rtol=0, atol=1e-12)  # a one-step rollout is predict
    assert model.rollout(walk, start, 20).shape == (20, 7)
    assert isinstance(model.to_casadi(), ca.Function)
    with pytest.raises(ValueError, match="start == "):
        model.rollout(walk, n, 1)
    # many starts at once: each the bits of its rollout alone (the same kernel on the same rows),
    # in the compiled path and in the NumPy reference
    starts = [50, 120, 300]
    for backend in ("auto", "numpy"):
        many = model.rollouts(walk, starts, 20, backend=backend)
        alone = np.stack([model.rollout(walk, s, 20, backend=backend) for s in starts])
        np.testing.assert_array_equal(many, alone)
    assert model.rollouts(walk, [], 5).shape == (0, 5, 7)
    with pytest.raises(ValueError, match="start == "):
        model.rollouts(walk, [50, n], 1)
    with pytest.raises(ValueError, match="starts must be a sequence of sample indices"):
        model.rollouts(walk, [50.5], 1)


def test_the_paper_networks_step_as_they_predict(walk):
    s = load_surrogate(RESULTS / "models")
    np.testing.assert_array_equal(s.predict(walk)[1:], s.step(walk["M"][1:], walk["q"][:-1]))
    with pytest.raises(ValueError, match="steps == 0, must be in"):
        s.rollout(walk, 10, 0)


def test_a_folder_of_an_unknown_format_is_refused_by_name(tmp_path):
    (tmp_path / "state_model.json").write_text('{"format": "someone.Else/3"}')
    with pytest.raises(ValueError, match=r"state_model.json records format 'someone.Else/3'"):
        load_surrogate(tmp_path)
