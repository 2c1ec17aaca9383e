"""scripts/gait_tradeoff.py: the gaits it compares and the numbers it reads (the run itself trains a
network per gait, minutes: `python scripts/gait_tradeoff.py`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bipedsym.control.walking import WalkGains
from scripts import gait_tradeoff

ROOT = Path(__file__).resolve().parents[1]


def test_a_gait_is_a_named_gait_or_a_search_file_with_changes():
    assert gait_tradeoff.gains_of("crouched") == WalkGains.of_gait("crouched")
    assert gait_tradeoff.gains_of("crouched:stance_knee=0.35, knee_ramp=0.8") == WalkGains.of_gait(
        "crouched").replace(stance_knee=0.35, knee_ramp=0.8)
    assert gait_tradeoff.gains_of(str(ROOT / "results" / "gait_search" / "stage4.json")) == WalkGains.of_gait("upright")
    for spec in gait_tradeoff.DEFAULT_GAITS:
        gait_tradeoff.gains_of(spec.split("=", 1)[1])  # every default gait is one


def test_a_bad_gait_is_refused_naming_it_before_any_walk(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(gait_tradeoff, "measure", lambda *a: pytest.fail("walked"))
    listed = tmp_path / "list.json"
    listed.write_text("[1, 2]")
    for bad in ("x=sideways", "x=crouched:kp_typo=1", "x=crouched:stance_knee=-1", "nolabel", f"x={listed}"):
        with pytest.raises(SystemExit) as exc:
            gait_tradeoff.main(["--gait", bad, "--out", str(tmp_path / "t")])
        assert exc.value.code == 2
        assert "--gait" in capsys.readouterr().err
    for args, named in ((["--seeds", "5-x"], "--seeds '5-x'"), (["--out", str(tmp_path / "no" / "t")], "--out"),
                        (["--out", str(listed.with_suffix(""))], "--out")):
        (tmp_path / "list.md").mkdir(exist_ok=True)  # OUT.md a folder: refused before any walk
        with pytest.raises(SystemExit) as exc:
            gait_tradeoff.main(["--gait", "x=crouched", *args])
        assert exc.value.code == 2 and named in capsys.readouterr().err
    (tmp_path / "list.md").rmdir()
    listed.unlink()
    assert not list(tmp_path.iterdir())


def test_the_ratios_are_read_from_the_unseen_seeds_walking_window():
    def entry(scale):
        coords = {c: {"ratio": {"persistence": scale * (i + 1)}} for i, c in enumerate(gait_tradeoff.COORDINATES)}
        other = {c: {"ratio": {"persistence": -1.0}} for c in gait_tradeoff.COORDINATES}
        windows = {"walking": {"coordinates": coords}, "paper": {"coordinates": other}}
        return {"unseen": {"1": {"one_step": {"windows": windows}}, "2": {}}}

    metrics = {"physics_models": {"physics": entry(10.0)}, "state_models": {"state_model": entry(100.0)}}
    ratios = gait_tradeoff.one_step_ratios(metrics)
    assert ratios["physics"] == {"y0": 10.0, "alpha": 20.0, "beta_L": 30.0, "gamma_L": 40.0}
    assert ratios["state_model"]["gamma_L"] == 400.0


def test_resolving_the_moments_and_forces_within_a_sample_makes_the_physics_near_exact():
    """The replay is the walk (checked inside, bit for bit); with each 0.5 ms step's own moments and
    forces the physics predicts a sample far better than with the sample's means."""
    ratios = gait_tradeoff.within_sample_ratios(WalkGains.of_gait("crouched"), duration=4.0, start=1.0)
    assert set(ratios) == {"mean", "pieces"}
    for c in gait_tradeoff.COORDINATES:
        assert ratios["pieces"][c] > 20 * ratios["mean"][c] > 20.0, (c, ratios)


def test_a_walk_that_ends_before_the_replay_is_refused_naming_why():
    with pytest.raises(RuntimeError, match=r"the walk ended \(fell: .*\) before the replay's 8 s"):
        gait_tradeoff.within_sample_ratios(WalkGains.of_gait("crouched").replace(kp_torso=1.0))
