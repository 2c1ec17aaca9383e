"""The data set: reproducible bytes, metadata that round-trips, falls that write nothing."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from bipedsym import Params, model
from bipedsym.cli import main
from bipedsym.control.walking import WalkGains
from bipedsym.pipeline import dataset
from bipedsym.sim.run import Trajectory

SHORT = dataset.DatasetSettings(duration=0.3)


def test_same_seed_same_bytes_and_another_seed_another_terrain(tmp_path):
    paths = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        traj, terrain, meta = dataset.make_walk(SHORT.replace(seed=seed))
        paths.append(dataset.write(tmp_path / name / "walk.npz", traj, terrain, meta))  # the json names its npz
    a, b, c = (p.read_bytes() for p in paths)
    assert a == b and paths[0].with_suffix(".json").read_bytes() == paths[1].with_suffix(".json").read_bytes()
    assert not np.array_equal(dataset.load(paths[0]).terrain, dataset.load(paths[2]).terrain)


def test_metadata_round_trips(tmp_path):
    traj, terrain, meta = dataset.make_walk(SHORT)
    path = dataset.write(tmp_path / "walk.npz", traj, terrain, meta)
    data = dataset.load(path)
    np.testing.assert_array_equal(data.q, traj.q)
    np.testing.assert_array_equal(data.contact, traj.contact)
    assert data.t.shape == (60,) and data.q.shape == (60, 7) and data.M.shape == (60, 4) and data.F.shape == (60, 4)
    assert Params(**data.meta["params"]) == Params()
    assert WalkGains(**data.meta["controller"]["gains"]) == WalkGains()
    for key in ("contact", "seed", "sample_dt", "step_dt", "integrator", "version", "terrain"):
        assert key in data.meta
    assert json.loads(path.with_suffix(".json").read_text()) == data.meta
    # A data set is the recorded Trajectory (what walk.npz does not store is None) with its terrain.
    assert isinstance(data, Trajectory) and len(data) == len(traj) and data.outcome == "ok"
    assert data.sliding is None and data.anchor is None
    np.testing.assert_array_equal(data.terrain, terrain.points)
    np.testing.assert_array_equal(data.command, traj.command)
    # a file written before the commands were recorded still loads, without them
    older = dict(np.load(path))
    del older["command"]
    plain = Trajectory(**{k: older[k] for k in ("t", "q", "qd", "M", "F", "contact")})
    old = dataset.write(tmp_path / "old.npz", plain, terrain, meta)
    assert "command" not in np.load(old).files and dataset.load(old).command is None
    bad = dict(older, command=np.zeros((60, 19)))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(ValueError, match=r"bad.npz: command has shape \(60, 19\), expected \(N, 20\)"):
        dataset.check_arrays(bad, tmp_path / "bad.npz")


def test_recorded_state_obeys_the_model():
    """The recorded walk is the model: the NumPy reference path, stepped independently of the
    compiled code, reproduces it, and the recorded tip forces account for the momentum change."""
    from bipedsym import simulate
    from bipedsym.control.walking import WalkingController, start_state

    traj, terrain, _ = dataset.make_walk(SHORT)
    p = Params()
    q0, qd0 = start_state(p, terrain)
    ref = simulate(p, terrain, WalkingController(p, terrain), q0, qd0, SHORT.duration, backend="numpy")
    np.testing.assert_allclose(traj.q, ref.q, atol=1e-9)
    np.testing.assert_allclose(traj.F, ref.F, atol=1e-6)
    A, A0 = model.mass_matrix(traj.q[-1], p), model.mass_matrix(q0, p)
    dp = A[:2] @ traj.qd[-1] - A0[:2] @ qd0
    impulse = (traj.F[:, [0, 1]] + traj.F[:, [2, 3]]).sum(0) * SHORT.sample_dt - [0.0, p.weight * traj.t[-1]]
    # RK4 quadrature of the stage forces matches the momentum change only to the step's accuracy,
    # and the walking PD laws run close to the step's stability limit: 0.5 % of the gross impulse.
    np.testing.assert_allclose(dp, impulse, atol=5e-3 * p.weight * traj.t[-1])


def test_a_fall_writes_nothing_and_says_why(tmp_path, capsys):
    cfg = tmp_path / "weak.toml"
    cfg.write_text("[controller]\nkp_knee = 5.0\nkp_torso = 5.0\n")
    out = tmp_path / "walk.npz"
    assert main(["dataset", "--config", str(cfg), "--duration", "5", "--out", str(out)]) == 1
    assert "walk failed, nothing written" in capsys.readouterr().err
    assert not out.exists() and not out.with_suffix(".json").exists()
    assert not list(tmp_path.glob(".*.tmp*"))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["dataset", "--duration", "-1"], "duration == -1.0, must be > 0"),
        (["dataset", "--seed", "-3"], "seed == -3, must be an integer >= 0"),
        (["dataset", "--seeds", "5-2"], "expected e.g. '0-999'"),
        (["dataset", "--workers", "2"], "give --seeds too"),
    ],
)
def test_bad_options(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_sweep_skips_written_seeds_and_survives_failures(tmp_path):
    settings = SHORT
    rows = dataset.sweep([0, 1], tmp_path, settings=settings, p=Params(), contact=dataset.ContactParams(),
                         gains=WalkGains(), workers=1, progress=False)
    assert [r["outcome"] for r in rows] == ["ok", "ok"]
    rows = dataset.sweep([0, 1], tmp_path, settings=settings, p=Params(), contact=dataset.ContactParams(),
                         gains=WalkGains(), workers=1, progress=False)
    assert [r["outcome"] for r in rows] == ["ok (existing)"] * 2
    weak = WalkGains(kp_knee=5.0, kp_torso=5.0)
    rows = dataset.sweep([7], tmp_path, settings=settings.replace(duration=5.0), p=Params(),
                         contact=dataset.ContactParams(), gains=weak, workers=1, progress=False)
    assert rows[0]["outcome"] == "failed" and "fell" in rows[0]["message"]


def test_sweep_on_a_dask_cluster_matches_local_processes(tmp_path):
    """`--scheduler`: the same seeds on a (local, in-process) Dask cluster write the same bytes."""
    distributed = pytest.importorskip("distributed")
    common = {"settings": SHORT, "p": Params(), "contact": dataset.ContactParams(), "gains": WalkGains(),
              "progress": False}
    local = dataset.sweep([0, 3], tmp_path / "local", workers=1, **common)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None) as cl:
        remote = dataset.sweep([0, 3], tmp_path / "dask", scheduler=cl.scheduler_address, **common)
    assert [r["outcome"] for r in remote] == [r["outcome"] for r in local] == ["ok", "ok"]
    for name in ("walk_00000.npz", "walk_00003.npz"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()


def test_robustness_cli_writes_table_json_and_curve(tmp_path, capsys):
    out = tmp_path / "rob.json"
    assert main(["robustness", "--seeds", "0-1", "--amplitudes-cm", "1,2", "--duration", "0.5", "--workers", "1",
                 "--soak", "12", "--out", str(out), "--figure", str(tmp_path / "rob.png")]) == 0
    doc = json.loads(out.read_text())
    table = doc["table"]
    assert doc["format"] == dataset.ROBUSTNESS_FORMAT and doc["seeds"] == [0, 1]
    assert doc["controller"]["gait"] == WalkGains().gait() and doc["controller"]["gains"] == WalkGains().as_dict()
    assert doc["settings"]["duration"] == 0.5 and "seed" not in doc["settings"]
    assert [row["seeds"] for row in table.values()] == [2, 2]
    assert all(row["success_rate"] == 1.0 for row in table.values())  # 0.5 s: the start from rest, flat ground
    # the data set's walk (its own 60 s) and the soak: walked, their gait against the paper's
    walk, soak = doc["walk"], doc["soak"]
    assert (walk["duration_s"], soak["duration_s"]) == (60.0, 12.0)
    assert walk["outcome"] == soak["outcome"] == "ok" and walk["walked_s"] == pytest.approx(60.0)
    # the data set itself (`make dataset`'s walk, written and read back): the same walk, the same gait
    data = dataset.load(dataset.write(tmp_path / "walk.npz", *dataset.make_walk()))
    assert walk["gait"] == json.loads(json.dumps(dataset.gait_summary(data)))
    md = (tmp_path / "rob.md").read_text()
    assert md.startswith("| final roughness") and "Seeds 0-1;" in md and "Soak: seed 0" in md
    assert (tmp_path / "rob.png").stat().st_size > 0


# -- sweeps that never reuse the wrong file -------------------------------------------------------

SWEEP = {"settings": SHORT, "p": Params(), "contact": dataset.ContactParams(), "gains": WalkGains(), "workers": 1,
         "progress": False}


@pytest.mark.parametrize(
    ("change", "recorded"),
    [
        ({"p": Params(m0=31.0)}, "params.m0 == 30.0, requested 31.0"),
        ({"contact": dataset.ContactParams(k_y=1.2e5)}, "contact.k_y == 100000.0, requested 120000.0"),
        ({"gains": WalkGains(kp_torso=1400.0)}, "controller.gains.kp_torso == 1434.7583597065905, requested 1400.0"),
        ({"settings": SHORT.replace(amplitude=0.01)}, "settings.amplitude == 0.02, requested 0.01"),
    ],
    ids=["params", "contact", "gains", "settings"],
)
def test_a_seed_file_of_other_settings_is_rewritten(tmp_path, change, recorded):
    [row] = dataset.sweep([0], tmp_path, **SWEEP)
    assert row["outcome"] == "ok" and row["file"] == "new"
    [row] = dataset.sweep([0], tmp_path, **SWEEP)
    assert row["outcome"] == "ok (existing)" and row["file"] == "skipped"
    [row] = dataset.sweep([0], tmp_path, **{**SWEEP, **change})
    assert row["outcome"] == "ok" and row["file"] == "rewritten"
    assert row["reason"] == f"recorded {recorded}"
    meta = dataset.load(tmp_path / "walk_00000.npz").meta
    assert not dataset.recorded_differences(meta, dataset.requested_record(
        0, {k: v for k, v in dataclasses.asdict(change.get("settings", SHORT)).items() if k != "seed"},
        change.get("p", Params()).as_dict(), change.get("contact", dataset.ContactParams()).as_dict(),
        change.get("gains", WalkGains()).as_dict()))
    [again] = dataset.sweep([0], tmp_path, **{**SWEEP, **change})
    assert again["file"] == "skipped" and again["settings_id"] == row["settings_id"]
    assert "rewritten (other settings recorded" in dataset.summary_table([row])
    assert f"seed 0: rewritten: recorded {recorded}" in dataset.summary_table([row])


def test_an_unreadable_seed_file_is_rewritten_and_a_stale_one_removed_when_the_walk_fails(tmp_path):
    dataset.sweep([0, 7], tmp_path, **SWEEP)
    (tmp_path / "walk_00000.npz").write_bytes(b"damaged")
    weak = {**SWEEP, "settings": SHORT.replace(duration=5.0), "gains": WalkGains(kp_knee=5.0, kp_torso=5.0)}
    rows = dataset.sweep([0, 7], tmp_path, **weak)
    assert [(r["outcome"], r["file"]) for r in rows] == [("failed", "removed"), ("failed", "removed")]
    assert not list(tmp_path.glob("walk_*"))  # no walk of other settings stands in for a seed of this sweep
    [row] = dataset.sweep([0], tmp_path, **SWEEP)
    (tmp_path / "walk_00000.npz").write_bytes(b"damaged")
    [row] = dataset.sweep([0], tmp_path, **SWEEP)
    assert row["file"] == "rewritten" and row["reason"].startswith("unreadable: ") and row["outcome"] == "ok"
    [row] = dataset.sweep([0], tmp_path, **SWEEP)
    assert row["file"] == "skipped"


def test_summary_rows_are_merged_by_seed(tmp_path):
    dataset.write_summary(tmp_path, [{"seed": 3, "outcome": "ok"}, {"seed": 1, "outcome": "failed"}])
    path, merged = dataset.write_summary(tmp_path, [{"seed": 1, "outcome": "ok"}, {"seed": 2, "outcome": "ok"}])
    assert merged == json.loads(path.read_text()) == [
        {"seed": 1, "outcome": "ok"}, {"seed": 2, "outcome": "ok"}, {"seed": 3, "outcome": "ok"}]
    path.write_text("[{")
    _, merged = dataset.write_summary(tmp_path, [{"seed": 5, "outcome": "ok"}])
    assert merged == [{"seed": 5, "outcome": "ok"}]
    assert (tmp_path / "summary.json.unreadable").read_text() == "[{"  # kept, not lost


def test_summary_writers_at_the_same_time_keep_every_row(tmp_path):
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(lambda s: dataset.write_summary(tmp_path, [{"seed": s, "outcome": "ok"}]), range(32)))
    assert [r["seed"] for r in dataset.read_summary(tmp_path)] == list(range(32))
    assert not list(tmp_path.glob(".*.tmp*"))


def test_two_sweeps_into_one_folder_at_the_same_time(tmp_path):
    """Seeds 0-1 and 2-3 swept by two processes at once: summary.json holds all four."""
    import subprocess
    import sys

    out = tmp_path / "sweep"
    cmds = [[sys.executable, "-m", "bipedsym", "dataset", "--seeds", seeds, "--out-dir", str(out), "--duration",
             "0.3", "--workers", "1"] for seeds in ("0-1", "2-3")]
    procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in cmds]
    results = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    rows = json.loads((out / "summary.json").read_text())
    assert [r["seed"] for r in rows] == [0, 1, 2, 3] and all(r["file"] == "new" for r in rows)
    assert sorted(p.name for p in out.glob("walk_*.npz")) == [f"walk_0000{s}.npz" for s in range(4)]
    assert "files: 2 new" in results[0][0] and "4 seeds in all" in results[0][0] + results[1][0]


def test_cli_sweep_says_what_it_did_with_each_file(tmp_path, capsys):
    argv = ["dataset", "--seeds", "0-1", "--out-dir", str(tmp_path), "--duration", "0.3", "--workers", "1"]
    assert main(argv) == 0
    assert "files: 2 new" in capsys.readouterr().out
    assert main([*argv[:2], "0-2", *argv[3:]]) == 0
    assert "files: 1 new, 2 skipped (same settings recorded)" in capsys.readouterr().out
    assert main([*argv, "--amplitude", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "files: 2 rewritten" in out and "seed 0: rewritten: recorded settings.amplitude == 0.02" in out
    assert "3 seeds in all; it now holds rows of 2 different settings" in out


def test_parse_seeds_keeps_order_and_drops_repeats():
    assert dataset.parse_seeds("3, 1-2,2,0") == [3, 1, 2, 0]
    with pytest.raises(ValueError, match=r"holds more than MAX_SEEDS"):
        dataset.parse_seeds(f"0-{dataset.MAX_SEEDS}")


def test_gait_summary_reads_the_walk_it_summarises(tmp_path):
    traj, terrain, meta = dataset.make_walk(dataset.DatasetSettings(duration=8.0))
    data = dataset.load(dataset.write(tmp_path / "walk.npz", traj, terrain, meta))
    summary = dataset.gait_summary(data)
    after = traj.t >= 3.0
    y0 = summary["coordinates"]["y0"]
    np.testing.assert_allclose(y0["mean"], traj.q[after, 1].mean(), rtol=1e-12)
    assert y0["min"] <= y0["mean"] <= y0["max"] and y0["paper_mean"] == dataset.PAPER_MEANS["y0"]
    assert summary["coordinates"]["beta_R"]["paper_mean"] is None  # the paper gives only the left leg
    distance = traj.q[after][-1, 0] - traj.q[after][0, 0]
    span = traj.t[after][-1] - traj.t[after][0]
    np.testing.assert_allclose(summary["speed"], distance / span, rtol=1e-12)
    np.testing.assert_allclose(summary["step_length"] * summary["cadence"], summary["speed"], rtol=1e-12)
    smooth = summary["smoothness"]
    assert 0.0 <= smooth["moment_power_high"] < 0.05 and smooth["at_moment_limit"] == 0.0  # crouched: ~0.01
    assert smooth["high_band_hz"] == pytest.approx(50.0)  # half the 100 Hz Nyquist frequency of 5 ms samples
    np.testing.assert_allclose(smooth["joint_rate_p99"], np.percentile(np.abs(traj.qd[after, 3:]), 99, axis=0))
    text = dataset.gait_markdown(summary)
    assert text.count("\n| ") == 6 and "step length" in text and "50 Hz" in text
    with pytest.raises(ValueError, match="not past start == 10.0 s"):
        dataset.gait_summary(data, start=10.0)
    short = dataset.load(dataset.write(tmp_path / "short.npz", *dataset.make_walk(dataset.DatasetSettings(duration=3))))
    assert dataset.gait_summary(short)["window_s"][0] == short.t[0]  # a short walk: summarised whole


def test_a_robustness_file_records_a_walk_that_falls_and_its_seeds_as_ranges_that_read_back():
    from bipedsym.sim.run import FallLimits

    # a torso-height limit above the standing start: the walk "falls" at once, recorded, nothing raised
    fell = dataset.walk_record(dataset.DatasetSettings(duration=1.0), Params(), dataset.ContactParams(), WalkGains(),
                               FallLimits(min_height=0.99))
    assert fell["outcome"] == "failed" and fell["gait"] is None and "fell" in fell["message"]
    assert fell["walked_s"] < 1.0 and (fell["seed"], fell["duration_s"]) == (0, 1.0)
    assert "**failed** after" in dataset._walk_record_markdown("Soak", fell)
    for seeds in ([0, 1, 2, 5], [7], [3, 1, 2], list(range(50)) + [60, 61, 63]):
        text = dataset._seed_ranges(seeds)
        assert dataset.parse_seeds(text) == seeds, text
    assert dataset._seed_ranges([0, 1, 2, 5]) == "0-2, 5"


def test_smoothness_tells_a_walk_that_shakes_at_the_sample_rate_from_one_that_does_not():
    t = np.arange(4000) * 0.005
    steps = 80.0 * np.sin(2 * np.pi * 1.7 * t)[:, None] * np.ones(4)  # moments that follow 1.7 Hz steps
    shake = 40.0 * (-1.0) ** np.arange(4000)[:, None] * np.ones(4)  # and a 100 Hz alternation on top
    qd = np.zeros((4000, 7))
    calm = dataset.smoothness(t, qd, steps, limit=400.0)
    shaking = dataset.smoothness(t, qd, steps + shake, limit=100.0)
    assert calm["moment_power_high"] == pytest.approx(0.0, abs=1e-12)
    # the alternation's power is (40^2) against the sine's (80^2 / 2): a third of the whole
    assert shaking["moment_power_high"] == pytest.approx(1 / 3, rel=1e-3)
    assert calm["at_moment_limit"] == 0.0 and shaking["at_moment_limit"] > 0.1
    assert dataset.smoothness(t, qd, steps)["at_moment_limit"] is None
    # coarser samples: the band moves with the Nyquist frequency, and the alternation is still seen there
    coarse = dataset.smoothness(t[::2], qd[::2], steps[::2] + shake[:2000], limit=100.0)
    assert coarse["high_band_hz"] == pytest.approx(25.0)
    assert coarse["moment_power_high"] == pytest.approx(1 / 3, rel=1e-3)


def test_figures_drawn_in_memory_are_the_bytes_written_to_a_file(tmp_path):
    """`dataset --figures` draws its figures into memory (nothing on disk while they are drawn, so a
    kill leaves no temporary GIF): the same bytes as drawn into a file."""
    import io

    from bipedsym import Params, Terrain
    from bipedsym.pipeline import figures

    p, terrain = Params(), Terrain.flat()
    q = np.tile([0.0, 1.2, 0.0, 0.2, -0.2, 0.1, 0.1], (40, 1))
    q[:, 0] = np.linspace(0, 0.2, 40)
    buf = io.BytesIO()
    figures.animation(q, terrain.points, p, buf, every=10, seconds=None)
    figures.animation(q, terrain.points, p, tmp_path / "walk.gif", every=10, seconds=None)
    assert buf.getvalue()[:6] == b"GIF89a" and buf.getvalue() == (tmp_path / "walk.gif").read_bytes()
    assert [f.name for f in tmp_path.iterdir()] == ["walk.gif"]


def test_robustness_refuses_a_seed_given_twice_naming_it_before_any_walk(tmp_path, monkeypatch):
    """The table counts each seed once: a repeated seed is refused up front (no walk, no partial file),
    not silently dropped."""
    monkeypatch.setattr(dataset, "sweep", lambda *a, **k: pytest.fail("walked before refusing the seeds"))
    with pytest.raises(ValueError, match=r"seeds: \[3, 5\] given more than once"):
        dataset.robustness([5, 3, 1, 3, 5], [0.01], settings=dataset.DatasetSettings(), p=Params(),
                           contact=dataset.ContactParams(), gains=WalkGains(), partial=tmp_path / "p.json")
    assert not any(tmp_path.iterdir())
