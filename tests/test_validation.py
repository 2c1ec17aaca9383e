"""Every value that enters is checked where it enters: a catalogue of bad inputs, each refused with
a message naming the key, the value and what is allowed, and the valid edge cases that still pass."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from bipedsym import ContactParams, FallLimits, JointCommand, Params, Terrain, config, model, simulate
from bipedsym._settings import NotARealNumber
from bipedsym.control.walking import WalkGains, WalkingController, start_state
from bipedsym.sim.ground import MAX_POINTS, check_step, lightest_tip_mass
from bipedsym.sim.integrators import INTEGRATORS, damper_limit, spring_limit

P = Params()
FLAT = Terrain.flat()


def standing(clearance=0.002):
    """Legs spread, tips `clearance` above y = 0, at rest."""
    return model.standing_state(P, spread=0.25, y_clearance=clearance)


def stand_still(t, q, qd):
    return np.zeros(4)


# --- settings records: one declared rule per field -------------------------------------------------


@pytest.mark.parametrize(
    ("record", "change", "message"),
    [
        (Params, {"m0": 1e308}, r"Params.m0 == 1e\+308, must be > 0 and <= 10000 \(kg, torso mass\)"),
        (Params, {"m0": True}, r"Params.m0 == True, must be a real number > 0 .*, not bool"),
        (Params, {"m1": 7 + 0j}, r"Params.m1 == \(7\+0j\), must be a real number .*, not complex"),
        (Params, {"l1": "0.5"}, r"Params.l1 == '0.5', must be a real number > 0 and <= 10 \(m, thigh length\)"),
        (Params, {"l2": None}, r"Params.l2 == None, must be a real number"),
        (Params, {"l0": 1000.0}, r"Params.l0 == 1000.0, must be > 0 and <= 10 \(m"),
        (Params, {"g": 981.0}, r"Params.g == 981.0, must be >= 0 and <= 100 \(m/s\^2"),
        (Params, {"I2": 1e9}, r"Params.I2 == 1000000000.0, must be >= 0 and <= 100000"),
        (Params, {"m2": 10**400}, r"Params.m2 == an integer of 401 digits, too large for a float"),
        (Params, {"r0": np.inf}, r"Params.r0 == inf, must be a finite number > 0"),
        (ContactParams, {"k_y": 1e12}, r"ContactParams.k_y == 1000000000000.0, must be > 0 and <= 1e\+09 \(N/m"),
        (ContactParams, {"b_x": -1.0}, r"ContactParams.b_x == -1.0, must be > 0"),
        (ContactParams, {"mu_s": True}, r"ContactParams.mu_s == True, must be a real number"),
        (ContactParams, {"mu_s": 50.0, "mu_k": 0.5}, r"ContactParams.mu_s == 50.0, must be > 0 and <= 10"),
        (WalkGains, {"kp_swing_hip": -1.0}, r"WalkGains.kp_swing_hip == -1.0, must be > 0 and <= 100000 \(N m/rad"),
        (WalkGains, {"kp_torso": 0}, r"WalkGains.kp_torso == 0.0, must be > 0"),
        (WalkGains, {"kd_torso": math.nan}, r"WalkGains.kd_torso == nan, must be a finite number >= 0 and <= 100"),
        (WalkGains, {"kd_knee": 1e4}, r"WalkGains.kd_knee == 10000.0, must be >= 0 and <= 100"),
        (WalkGains, {"t_c": 1e9}, r"WalkGains.t_c == 1000000000.0, must be > 0 and <= 10 \(s"),
        (WalkGains, {"speed": True}, r"WalkGains.speed == True, must be a real number >= 0 and <= 5 \(m/s"),
        (WalkGains, {"alpha_d": 0.1 + 0.2j}, r"WalkGains.alpha_d == \(0.1\+0.2j\), must be a real number"),
        (WalkGains, {"clearance": "6 cm"}, r"WalkGains.clearance == '6 cm', must be a real number >= 0 and <= 1"),
        (WalkGains, {"clearance": 60.0}, r"WalkGains.clearance == 60.0, must be >= 0 and <= 1 \(m"),
        (WalkGains, {"descend_fraction": 1.0}, r"WalkGains.descend_fraction == 1.0, must be > 0 and < 1"),
        (WalkGains, {"tau_v": 0.0}, r"WalkGains.tau_v == 0.0, must be > 0"),
        (WalkGains, {"limit": -400.0}, r"WalkGains.limit == -400.0, must be > 0"),
        (WalkGains, {"t_min": 0.5}, r"WalkGains.t_min == 0.5 exceeds WalkGains.t_max == 0.38"),
        (FallLimits, {"max_tilt": -1.0}, r"FallLimits.max_tilt == -1.0, must be > 0, or inf \(rad"),
        (FallLimits, {"min_height": 1.0}, r"FallLimits.min_height == 1.0, must be < 1, or -inf"),
        (FallLimits, {"max_penetration": math.nan}, r"FallLimits.max_penetration == nan, must be a number > 0"),
        (FallLimits, {"max_tilt": True}, r"FallLimits.max_tilt == True, must be a real number"),
    ],
)
def test_bad_settings_are_refused_naming_key_value_and_rule(record, change, message):
    with pytest.raises(ValueError, match=message):
        record(**change)
    with pytest.raises(ValueError, match=message):
        record.from_mapping(change)


def test_a_wrong_type_is_both_a_type_error_and_a_value_error():
    with pytest.raises(NotARealNumber) as info:
        WalkGains(kp_knee="stiff")
    assert isinstance(info.value, TypeError) and isinstance(info.value, ValueError)


@pytest.mark.parametrize("record", [Params, ContactParams, WalkGains, FallLimits])
def test_every_field_declares_its_rule(record):
    rules = record.rules()
    assert list(rules) == list(record.names())
    assert all(rules.values())


@pytest.mark.parametrize("value", [np.float64(25.0), np.float32(25.0), np.int64(25), 25, np.int8(25)])
def test_numpy_scalars_and_ints_are_numbers_stored_as_float(value):
    for built, name in ((Params(m0=value), "m0"), (WalkGains(kp_torso=value), "kp_torso"),
                        (ContactParams(b_y=value), "b_y"), (FallLimits(max_penetration=value), "max_penetration")):
        assert type(getattr(built, name)) is float and getattr(built, name) == 25.0
    assert Params(m0=value) == Params(m0=25.0)


def test_bounds_themselves_and_switches_are_allowed():
    Params(m0=1e4, l0=10.0, g=0.0, I0=1e5)
    ContactParams(k_y=1e9, b_y=1e6, mu_s=10.0, mu_k=10.0)
    WalkGains(speed=0.0, k0=0.0, rate_feedforward=2.0, alpha_d=-1.0)
    off = FallLimits(min_height=-np.inf, max_tilt=np.inf, max_penetration=np.inf)
    assert off.min_height == -math.inf and off.max_penetration == math.inf


def test_defaults_are_unchanged_by_validation():
    assert WalkGains() == WalkGains(**WalkGains().as_dict())
    assert WalkGains().as_dict()["kp_torso"] == 1434.7583597065905 and WalkGains().stance_knee == 0.21267318614408523
    assert FallLimits().as_dict() == {"min_height": 0.5, "max_tilt": 1.2, "max_penetration": 0.05}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[controller]\nkp_torso = -5.0\n", r"\[controller\]: WalkGains.kp_torso == -5.0, must be > 0"),
        ("[controller]\nspeed = true\n", r"\[controller\]: WalkGains.speed == True, must be a real number"),
        ("[controller]\nspeed = '0.9'\n", r"WalkGains.speed == '0.9', must be a real number"),
        ("[contact]\nk_y = 1e300\n", r"\[contact\]: ContactParams.k_y == 1e\+300, must be > 0 and <= 1e\+09"),
        ("[params]\nm0 = [30.0]\n", r"\[params\]: Params.m0 == \[30.0\], must be a real number"),
    ],
)
def test_config_files_get_the_same_checks(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        config.load(path)


def test_config_ints_are_accepted_where_floats_are_expected(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text("[controller]\nspeed = 1\nlimit = 300\n[params]\nm0 = 25\n")
    cfg = config.load(path)
    assert cfg["controller"].speed == 1.0 and cfg["controller"].limit == 300.0 and cfg["params"].m0 == 25.0


# --- terrain: bounded, real ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Terrain.rough(0, length=1e12), r"length == 1000000000000.0, must be >= -1e\+06 and <= 1e\+06 \(m\)"),
        (lambda: Terrain.rough(0, length=1e5, segment=(1e-3, 1e-3)),
         rf"would make up to 1e\+08 points, more than MAX_POINTS == {MAX_POINTS}"),
        (lambda: Terrain.rough(0, segment=(1e-12, 1e-12)), r"more than MAX_POINTS"),
        (lambda: Terrain.rough(0, amplitude=1000.0), r"amplitude == 1000.0, must be >= 0 and <= 1 \(m"),
        (lambda: Terrain.rough(0, amplitude=-0.01), r"amplitude == -0.01, must be >= 0"),
        (lambda: Terrain.rough(0, amplitude=0.02 + 0j), r"amplitude == \(0.02\+0j\), must be a real number"),
        (lambda: Terrain.rough(0, amplitude=math.nan), r"amplitude == nan, must be a finite number"),
        (lambda: Terrain.rough(-1), r"seed == -1, must be an integer >= 0"),
        (lambda: Terrain.rough(1.5), r"seed == 1.5, must be an integer >= 0"),
        (lambda: Terrain.rough(True), r"seed == True, must be an integer >= 0"),
        (lambda: Terrain.rough(0, amplitude_at=2.0), r"amplitude_at == 2.0 must exceed flat_until == 3.0"),
        (lambda: Terrain.rough(0, x_start=5.0), r"x_start == 5.0 must be below flat_until == 3.0"),
        (lambda: Terrain.rough(0, segment=(0.1,)), r"segment == \(0.1,\), must be a pair \(min, max\)"),
        (lambda: Terrain.rough(0, segment=(0.3, 0.1)), r"segment == \(0.3, 0.1\), must satisfy 0 < min <= max"),
        (lambda: Terrain.rough(0, segment=("a", 0.1)), r"segment\[0\] == 'a', must be a real number"),
        (lambda: Terrain.from_points(np.array([[0, 0], [1, 1j]])), r"terrain points must be an array of real "
                                                                   r"numbers, got complex entries"),
        (lambda: Terrain.from_points([[False, True], [True, False]]), r"got bool entries"),
        (lambda: Terrain.from_points([[0, 0], [1e7, 0]]), r"within 1e\+06 m of the origin .* magnitude 1e\+07"),
        (lambda: Terrain(np.zeros((MAX_POINTS + 1, 2))), rf"{MAX_POINTS + 1} points, more than MAX_POINTS"),
        (lambda: Terrain.slope(math.pi / 2), r"angle == 1.57.*, must be > -1.5708 and < 1.5708 \(rad"),
        (lambda: Terrain.flat(height=math.nan), r"height == nan, must be a finite number"),
        (lambda: Terrain.flat(x_max=True), r"x_max == True, must be a real number"),
    ],
)
def test_bad_terrains_are_refused_before_anything_is_built(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_valid_terrain_edge_cases():
    np.testing.assert_array_equal(Terrain.rough(np.int64(3)).points, Terrain.rough(3).points)
    assert Terrain.rough(0, amplitude=0).points[:, 1].max() == 0.0
    assert Terrain.from_points([[0, 0], [1, 1], [2, 0]]).height_at(0.5) == 0.5  # ints are numbers
    assert Terrain.slope(np.float64(0.1)).height_at(1.0) == pytest.approx(math.tan(0.1))


# --- simulate: the start state, the step, the run's size -----------------------------------------


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda q: q - [0, 0.3, 0, 0, 0, 0, 0], r"q0 starts the L tip 0.29.* m below the ground .* deeper than "
                                                 r"FallLimits.max_penetration == 0.05 m: raise y0"),
        (lambda q: q - [0, 2.0, 0, 0, 0, 0, 0], r"q0 starts the torso centre 0.73.* m below the ground "
                                                 r"\(at x == 0 m\): raise y0"),
        (lambda q: q * (1 + 0j), r"q0 must be an array of real numbers, got complex entries"),
        (lambda q: [str(v) for v in q], r"q0 must be an array of real numbers, got str entries"),
    ],
)
def test_bad_start_states_are_refused_before_the_run(change, message):
    q0, qd0 = standing()
    with pytest.raises(ValueError, match=message):
        simulate(P, FLAT, stand_still, change(q0), qd0, 0.01)


def test_a_batch_names_the_robot_that_starts_below_the_ground():
    from bipedsym import simulate_batch

    q0, qd0 = standing()
    starts = np.stack([q0, q0 - [0, 0.3, 0, 0, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"robot 1: q0 starts the L tip"):
        simulate_batch(P, FLAT, stand_still, starts, qd0, 0.01)


def test_a_shallow_penetration_at_the_start_is_allowed():
    """A continued run starts with its tips a few millimetres in the ground: anchored, not refused."""
    q0, qd0 = standing(clearance=-0.003)
    assert simulate(P, FLAT, stand_still, q0, qd0, 0.01).outcome == "ok"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"duration": True}, r"duration == True, must be a real number > 0 \(s\), not bool"),
        ({"duration": 1e9}, r"duration == 1000000000.0 s is 2e\+11 samples .* more than MAX_SAMPLES == 1000000"),
        ({"step_dt": 1e-9}, r"5e\+06 steps of step_dt == 1e-09, more than MAX_SUBSTEPS == 1000"),
        ({"sample_dt": 1 + 0j}, r"sample_dt == \(1\+0j\), must be a real number > 0"),
        ({"contact": ContactParams(k_y=1e8)}, r"ground too stiff for the integration step: ContactParams.k_y == "
                                              r"1e\+08 N/m.* exceeds the stability limit 2.83; use step_dt == "),
        ({"contact": ContactParams(k_x=1e7), "integrator": "euler"}, r"ContactParams.k_x == 1e\+07 .* exceeds the "
                                                                     r"stability limit 2; use step_dt"),
        ({"p": Params(m2=1e-4)}, r"ground too stiff .* lightest effective tip mass m_e ~ 2.5e-05 kg .* "
                                 r"or softer ground"),
    ],
)
def test_bad_run_settings_are_refused(kwargs, message):
    q0, qd0 = standing()
    args = {"duration": 0.01, "p": P, **kwargs}
    p, duration = args.pop("p"), args.pop("duration")
    with pytest.raises(ValueError, match=message):
        simulate(p, FLAT, stand_still, q0, qd0, duration, **args)


def test_wrong_record_types_are_refused():
    q0, qd0 = standing()
    with pytest.raises(TypeError, match="contact must be a bipedsym.ContactParams, got dict"):
        simulate(P, FLAT, stand_still, q0, qd0, 0.01, contact={"k_y": 1e5})
    with pytest.raises(TypeError, match="limits must be a bipedsym.FallLimits, got str"):
        simulate(P, FLAT, stand_still, q0, qd0, 0.01, limits="none")


def test_damping_beyond_the_stable_step_warns_with_the_fix():
    q0, qd0 = standing()
    with pytest.warns(RuntimeWarning, match=r"ground damping beyond the stable step: ContactParams.k_y == 100000 "
                                            r"N/m, b_y == 5000 .* use step_dt == .* or less damping \(b_y <= "):
        simulate(P, FLAT, stand_still, q0, qd0, 0.01, contact=ContactParams(b_y=5e3))


@pytest.mark.parametrize("integrator", sorted(INTEGRATORS))
def test_default_ground_and_step_pass_the_stability_check_silently(integrator):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_step(ContactParams(), P, integrator, 0.0005, 0.005)
        check_step(ContactParams(), P.with_link_inertias(), integrator, 0.0005, 0.005)


def test_stability_limits_are_the_textbook_ones():
    """RK4 on an undamped spring: omega dt < 2 sqrt(2); on a damper: c dt < 2.785; semi-implicit Euler: 2, 2."""
    rk4, euler = INTEGRATORS["rk4"], INTEGRATORS["euler"]
    assert spring_limit(rk4) == pytest.approx(2 * math.sqrt(2), rel=1e-5)
    assert damper_limit(rk4) == pytest.approx(2.785293, rel=1e-5)
    assert spring_limit(euler) == pytest.approx(2.0, rel=1e-5)
    assert damper_limit(euler) == pytest.approx(2.0, rel=1e-5)
    assert lightest_tip_mass(P) == pytest.approx(0.33, abs=0.01)  # the README's "about 0.4 kg" order


def test_numpy_numbers_are_accepted_by_simulate():
    q0, qd0 = standing()
    traj = simulate(P, FLAT, stand_still, q0.tolist(), [0] * 7, np.float64(0.02), sample_dt=np.float64(0.005),
                    step_dt=np.float64(0.0005))
    assert traj.outcome == "ok" and len(traj) == 4 and type(traj.settings["sample_dt"]) is float


# --- the walking controller ----------------------------------------------------------------------


def test_walking_controller_arguments_are_checked():
    with pytest.raises(ValueError, match=r"sample_dt == 0.0, must be > 0 and <= 1 \(s"):
        WalkingController(P, FLAT, sample_dt=0.0)
    with pytest.raises(ValueError, match=r"stance == 2, must be 0 \(left\) or 1 \(right\)"):
        WalkingController(P, FLAT, stance=2)
    with pytest.raises(ValueError, match=r"stance == True"):
        WalkingController(P, FLAT, stance=True)
    with pytest.raises(TypeError, match=r"gains must be a bipedsym WalkGains \(WalkGains.from_mapping builds one"):
        WalkingController(P, FLAT, {"kp_torso": 1000.0})
    with pytest.raises(TypeError, match="terrain must be a bipedsym Terrain"):
        WalkingController(P, np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"lead == nan, must be a finite number \(m\)"):
        start_state(P, FLAT, lead=math.nan)
    c = WalkingController(P, FLAT, WalkGains(kp_torso=np.float64(1400.0)), stance=np.int64(1),
                          sample_dt=np.float64(0.005))
    assert c.stance == 1 and type(c.sample_dt) is float


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.update(q=a["q"][:, :6]), r"q has shape \(\d+, 6\), expected \(N, 7\)"),
        (lambda a: a.update(M=a["M"][:-1]), r"M has \d+ rows, t has \d+"),
        (lambda a: a["qd"].__setitem__((3, 2), np.nan), r"qd holds non-finite entries \(the first at index \[3, 2\]\)"),
        (lambda a: a.update(F=a["F"].astype(complex)), r"F holds complex128 entries, expected real numbers"),
        (lambda a: a.update(t=a["t"][::-1].copy()), r"t must hold at least 2 strictly increasing times"),
        (lambda a: a.update(terrain=a["terrain"][:, :1]), r"terrain has shape \(\d+, 1\), expected \(N, 2\)"),
    ],
    ids=["q columns", "M rows", "qd NaN", "F complex", "t decreasing", "terrain columns"],
)
def test_a_data_set_with_a_bad_schema_is_refused_naming_the_file_and_array(tmp_path, change, message):
    from bipedsym.pipeline import dataset

    p = Params()
    q0, qd0 = np.array([0.0, 1.3, 0.0, 0.2, -0.2, 0.1, 0.1]), np.zeros(7)
    traj = simulate(p, Terrain.flat(), lambda t, q, qd: JointCommand(q0[3:], kp=300.0, kd=3.0), q0, qd0, 0.2)
    good = dataset.write(tmp_path / "good.npz", traj, Terrain.flat(), {"params": p.as_dict()})
    arrays = dict(np.load(good))
    change(arrays)
    from bipedsym import _io

    bad = _io.write_pair(tmp_path / "bad.npz", arrays, {"params": p.as_dict()})
    with pytest.raises(ValueError, match=message) as info:
        dataset.load(bad)
    assert "bad.npz" in str(info.value)
    assert dataset.load(good).q.shape == traj.q.shape


# --- one rule for command values: real numbers, as model inputs (issue #25) ---------------------

@pytest.mark.parametrize("backend", ["compiled", "numpy"])
@pytest.mark.parametrize(("out", "match"), [
    (lambda: [1j, 0.0, 0.0, 0.0], "complex"),
    (lambda: np.array([1.0 + 2j, 0, 0, 0]), "complex"),
    (lambda: [True, True, False, False], "bool"),
    (lambda: np.array([True, False, True, False]), "bool"),
    (lambda: None, "returned None"),
    (lambda: JointCommand(np.array([True, False, True, False]), 300.0, 3.0), "bool entry"),
    (lambda: JointCommand([0.1, 0.1, 0.0, 0.0], [300.0, 300.0, 300.0, True], 3.0), "bool entry"),
    (lambda: JointCommand(0.1, 300.0, 3.0, feedforward=1j), "complex entry"),
    (lambda: JointCommand(0.1, 300.0, 3.0, limit=True), "bool entry"),
])
def test_controller_outputs_that_numpy_would_cast_are_refused(backend, out, match):
    """Complex moments (imaginary part dropped), bools (taken as 1.0/0.0) and None are refused with a
    clear message on both backends, as model inputs are, before the sample runs."""
    p = Params()
    q0 = np.array([0.0, 1.3, 0.0, 0.2, -0.2, 0.0, 0.0])
    with pytest.raises(ValueError, match=match):
        simulate(p, Terrain.flat(), lambda t, q, qd: out(), q0, np.zeros(7), 0.02, backend=backend)


def test_model_functions_refuse_an_overflowing_result_and_standing_state_checks_its_angles():
    from bipedsym import model

    p = Params()
    q, qd = model.standing_state(p)
    assert np.isfinite(model.energy(q, qd, p))
    with pytest.raises(ValueError, match="energy overflows"):
        model.energy(q, qd + 1e160, p)
    for kwargs, name in (({"knee": math.nan}, "knee"), ({"knee": -0.1}, "knee"), ({"spread": math.inf}, "spread"),
                         ({"y_clearance": math.nan}, "y_clearance")):
        with pytest.raises(ValueError, match=name):
            model.standing_state(p, **kwargs)


def test_lm_refuses_a_nan_start_and_does_not_call_overflow_convergence():
    import torch

    from bipedsym.learn.lm import lm_minimize

    x = torch.linspace(0, 1, 20, dtype=torch.float64)
    y = 2 * x + 1

    def residual(th):
        return th[0] * x + th[1] - y

    with pytest.raises(ValueError, match="theta0 has 1 non-finite"):
        lm_minimize(residual, [math.nan, 0.0])
    with pytest.raises(ValueError, match="residual at theta0 holds NaN"):
        lm_minimize(lambda th: residual(th) * math.nan, [0.0, 0.0])
    res = lm_minimize(lambda th: residual(th) * 1e300 * th[0], [1e10, 1.0], max_epochs=5)  # overflows to inf
    assert not math.isfinite(res.history["grad_norm"][-1]) and res.stop_reason == "non_finite"
