"""A walking controller for the point-foot biped on rough ground: SIMBICON-style stance and torso
control (Yin, Loken & van de Panne, 2007) with a planned, terrain-aware swing-tip path.

Only the four joint moments act; the feet are points. Each sample the controller decides, per joint,
a PD law that the simulator evaluates at every integration step (`JointCommand`):

* finite-state machine: the stance leg switches when the swing tip touches the ground after a
  minimum step time `t_min` while ahead of the stance tip (or at `t_max`);
* foot placement: the landing point lies ahead of the centre of mass by t_c v k, with
  k = k0 + k_s (v - speed) (a fraction of the capture-point offset t_c v, t_c ~ sqrt(h/g); less
  when too slow, more when too fast: the speed regulation), v low-pass filtered over `tau_v`.
  A step the body is too slow to vault over (landing point within `min_step` of the stance tip)
  is held back, the tip hovering, until the body has come forward; the point is frozen once the
  tip starts its descent;
* swing tip: from its lift-off point to the landing point along a smooth path (`swing_time`) that
  rises to `clearance` above the highest ground it still has to pass (never below
  `min_clearance` over it: terrain-aware, the controller reads the terrain) and descends onto the
  landing point, `press` below the ground; two-link inverse kinematics turns the path point into
  swing hip and knee targets, with the targets' rates fed forward to the held damping;
* stance hip: PD that holds the torso's world pitch alpha at alpha_d + c_a (speed - v) (leaning
  forward when too slow); the swing hip's moment on the torso is subtracted, as in SIMBICON;
* stance knee: moves from its touch-down angle to its goal over `knee_ramp` s; the goal is
  `stance_knee`, or with `height_share` > 0 partly the flexion that keeps the hip `hip_height` above
  the ground's mean around the stance tip. The defaults (10 s, share 0) hold it near its touch-down
  angle: straightening it within the step, let alone a step change, pushes the body off the ground
  in mid-stance, the main cause of falls on rough ground (docs/walking.md); with `push_torque` > 0
  it also pushes off (an extension moment) once the centre of mass has passed over the stance tip;
* moment limits on every joint.

Angles: the thigh's world-frame forward angle is beta - alpha (paper's Fig. 1: beta is relative to
the torso, alpha the torso lean); the knee flexion gamma puts the knee in front of the hip-tip line.

The algorithm is implemented once, in C (``bipedsym/csrc/walking.c``); `WalkingController` holds
its state and calls it. This module holds its gains (`WalkGains`) and the standing start.
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np

from bipedsym._settings import Interval, Settings, quantity
from bipedsym.control import compiled_walking
from bipedsym.model.kinematics import MAX_REACH, MIN_REACH_MARGIN
from bipedsym.model.params import Params
from bipedsym.sim.command import JointCommand
from bipedsym.sim.ground import Terrain
from bipedsym.sim.run import SAMPLE_DT
from bipedsym.sim.vector_field import COMMAND, N_COMMAND, N_Q

if TYPE_CHECKING:
    from bipedsym.sim.compiled import CompiledController


# Ranges of the gains: wide enough for any tuning of this controller (a search multiplies the
# defaults by log-normal factors), narrow enough to catch a slip of sign or unit. The controller
# is built for a leg of about 1 m (its 0.45 m reach ahead of the hip is fixed), so none of its
# gait distances exceeds 1 m and no time 10 s. The in-loop PD runs at every integration step on
# joint directions with ~1.4e-3 kg m^2 of inertia: kp above 1e5 N m/rad (dt sqrt(kp/I) = 4.2 at
# 0.5 ms) or kd above 100 N m s/rad (kd dt / I = 36) cannot be integrated at any step a walk uses.
class _Bounds(TypedDict, total=False):
    """Bounds keywords of `quantity` (a range shared by several gains)."""

    gt: float
    ge: float
    lt: float
    le: float


_TIME: _Bounds = {"gt": 0, "le": 10.0}
_DISTANCE: _Bounds = {"ge": 0, "le": 1.0}
_KP: _Bounds = {"gt": 0, "le": 1.0e5}
_KD: _Bounds = {"ge": 0, "le": 100.0}
_KD_SLOW: _Bounds = {"ge": 0, "le": 1.0e3}

@dataclass(frozen=True, kw_only=True)
class WalkGains(Settings):
    """Gains of `WalkingController` (SI units: rad, N m/rad, N m s/rad, s, m, m/s).

    Each PD law has an in-loop part (kp, kd: evaluated every integration step) and a slow damping
    part (kd_*_slow) on rates measured over the last two samples and held for the next: the
    point-mass links leave some joint directions with ~1e-3 kg m^2 of inertia, which caps the
    in-loop kd at a few N m s/rad (kd dt / I < 2.8 for RK4), far below what damps the heavy links.

    Every gain is validated when built (`WalkGains.rules()` lists each range): times in (0, 10] s,
    gait distances in [0, 1] m, kp in (0, 1e5] N m/rad, in-loop kd in [0, 100] and held kd in
    [0, 1e3] N m s/rad, the swing's rise and descent fractions in (0, 1], t_min <= t_max; the
    comments above the class say why.

    The defaults with 16 digits are the best candidate of the random search of
    scripts/search_gains.py, kept as found (rounded, they would change the walk); the round values
    were set by hand and not searched, or searched and kept. docs/walking.md ("Where the gains come
    from") gives the search's stages, seeds and what was tried and measured.
    """

    speed: float = quantity(0.9, "m/s", "target walking speed", ge=0, le=5.0)
    # foot placement
    t_c: float = quantity(0.2867030134487327, "s", "capture-point time constant ~ sqrt(hip height / g)", **_TIME)
    k0: float = quantity(0.545, "-", "landing point ahead of the COM, as a fraction of t_c v (set by hand: "
                         "~0.9 m/s)", ge=0, le=2.0)
    k_s: float = quantity(0.23382966424461443, "s/m", "landing fraction added per m/s of speed excess", ge=0, le=10.0)
    tau_v: float = quantity(0.08819615178733958, "s", "low-pass time constant of the COM velocity used for "
                            "placement", **_TIME)
    min_step: float = quantity(0.1083669401909857, "m", "the landing point is at least this far ahead of the "
                               "stance tip", **_DISTANCE)
    # swing-tip path
    swing_time: float = quantity(0.31349562178262214, "s", "duration of the planned swing path", **_TIME)
    clearance: float = quantity(0.06, "m", "tip height above the highest ground still to pass", **_DISTANCE)
    min_clearance: float = quantity(0.019295647216705233, "m", "never planned lower than this above that ground",
                                    **_DISTANCE)
    rise_fraction: float = quantity(0.23923801867008887, "-", "part of the swing spent lifting the tip",
                                    gt=0, le=1.0)
    descend_fraction: float = quantity(0.6, "-", "part of the swing after which the tip descends to the landing "
                                       "point", gt=0, lt=1.0)
    landing_zone: float = quantity(0.04, "m", "ground within this distance before the landing point is not cleared",
                                   **_DISTANCE)
    press: float = quantity(0.013420444284413857, "m", "the landing target lies this far below the ground (a firm "
                            "touch-down)", **_DISTANCE)
    # swing leg PD
    kp_swing_hip: float = quantity(479.44963764840924, "N m/rad", "swing hip stiffness", **_KP)
    kd_swing_hip_slow: float = quantity(31.15404331222759, "N m s/rad", "swing hip held damping", **_KD_SLOW)
    kp_swing_knee: float = quantity(299.652765901152, "N m/rad", "swing knee stiffness", **_KP)
    kd_swing_knee_slow: float = quantity(9.263286457919492, "N m s/rad", "swing knee held damping", **_KD_SLOW)
    rate_feedforward: float = quantity(0.8132572757566491, "-", "share of the targets' rates fed forward to the "
                                       "held damping", ge=0, le=2.0)
    # torso and stance leg
    alpha_d: float = quantity(0.124, "rad", "torso lean target", ge=-1.0, le=1.0)
    c_a: float = quantity(0.07167911201635167, "rad s/m", "torso lean per m/s of speed deficit", ge=0, le=2.0)
    kp_torso: float = quantity(1434.7583597065905, "N m/rad", "stance hip stiffness on the torso pitch", **_KP)
    kd_torso: float = quantity(3.0, "N m s/rad", "stance hip in-loop damping", **_KD)
    kd_torso_slow: float = quantity(9.967214876576575, "N m s/rad", "stance hip held damping", **_KD_SLOW)
    kp_knee: float = quantity(1356.7472989148712, "N m/rad", "stance knee stiffness", **_KP)
    kd_knee: float = quantity(2.0, "N m s/rad", "knee in-loop damping (stance and swing)", **_KD)
    kd_knee_slow: float = quantity(13.758368442405587, "N m s/rad", "stance knee held damping", **_KD_SLOW)
    stance_knee: float = quantity(0.21267318614408523, "rad", "stance knee flexion it moves to over knee_ramp",
                                  ge=0, le=2.0)
    knee_ramp: float = quantity(10.0, "s", "time the stance knee's target takes from its touch-down angle to "
                                "its goal", **_TIME)
    height_share: float = quantity(0.0, "-", "share of the stance knee's goal that keeps the hip hip_height above "
                                   "the ground (0: the goal is stance_knee)", ge=0, le=1.0)
    hip_height: float = quantity(0.99, "m", "hip height above the ground around the stance tip (height_share)",
                                 **_DISTANCE)
    ground_window: float = quantity(0.3, "m", "the ground's height is averaged over the stance tip +- this",
                                    **_DISTANCE)
    kd_hip: float = quantity(3.0, "N m s/rad", "in-loop damping of the swing hip", **_KD)
    # stance switching
    air_tol: float = quantity(0.005, "m", "at t_max, switch only if the swing tip is within this height of the "
                              "ground", **_DISTANCE)
    t_air: float = quantity(0.3, "s", "switch anyway this long after t_max", ge=0, le=10.0)
    t_min: float = quantity(0.26045728851253563, "s", "minimum step time", **_TIME)
    t_max: float = quantity(0.38667206549307886, "s", "step time after which the stance may switch in the air",
                            **_TIME)
    limit: float = quantity(400.0, "N m", "moment limit on every joint", gt=0, le=1.0e4)
    push_torque: float = quantity(0.0, "N m", "stance knee extension moment added once the centre of mass is ahead "
                                  "of the stance tip (a push-off; 0: none)", ge=0, le=400.0)

    what = "controller gain"
    order = (("t_min", "t_max", "the minimum step time cannot exceed the maximum"),)

    @classmethod
    def of_gait(cls, name: str, **changes: float) -> WalkGains:
        """The gains of the named gait (`GAITS`), with `changes` applied; an unknown name is refused,
        listing the names."""
        if name not in GAITS:
            raise ValueError(f"gait == {name!r}, must be one of {sorted(GAITS)}")
        unknown = sorted(set(changes) - set(cls.names()))
        if unknown:
            raise ValueError(f"unknown {cls.what}(s) {unknown}; allowed: {list(cls.names())}")
        return cls(**{**GAITS[name], **changes})

    @classmethod
    def from_mapping(cls, values: Mapping) -> WalkGains:
        """Build from a mapping (a settings table, a walk.json's recorded gains), refusing unknown
        keys by name. A key ``gait`` names the gait (`GAITS`) the other keys change (a settings
        file's ``[controller] gait = "crouched"``); without it they change the defaults."""
        values = dict(values)
        gait = values.pop("gait", None)
        if gait is not None and (not isinstance(gait, str) or gait not in GAITS):
            raise ValueError(f"gait == {gait!r}, must be one of {sorted(GAITS)}")
        unknown = sorted(set(values) - set(cls.names()))
        if unknown:
            raise ValueError(f"unknown {cls.what}(s) {unknown}; allowed: {['gait', *cls.names()]}")
        return cls(**values) if gait is None else cls.of_gait(gait, **values)

    def gait(self) -> str | None:
        """The name of the gait (`GAITS`) these gains are exactly, or None when they differ from each."""
        return next((name for name, values in GAITS.items() if self == WalkGains(**values)), None)


#: The crouched gait: the data set's walk of bipedsym 0.1 and today's defaults (the stance knee held at
#: its touch-down angle, about 0.9 rad; torso 1.19 m high), every gain, so that its results can be
#: reproduced whatever the defaults become (`WalkGains.of_gait("crouched")`, ``[controller] gait =
#: "crouched"``).
CROUCHED: dict[str, float] = {
    "speed": 0.9, "t_c": 0.2867030134487327, "k0": 0.545, "k_s": 0.23382966424461443, "tau_v": 0.08819615178733958,
    "min_step": 0.1083669401909857, "swing_time": 0.31349562178262214, "clearance": 0.06,
    "min_clearance": 0.019295647216705233, "rise_fraction": 0.23923801867008887, "descend_fraction": 0.6,
    "landing_zone": 0.04, "press": 0.013420444284413857, "kp_swing_hip": 479.44963764840924,
    "kd_swing_hip_slow": 31.15404331222759, "kp_swing_knee": 299.652765901152,
    "kd_swing_knee_slow": 9.263286457919492, "rate_feedforward": 0.8132572757566491, "alpha_d": 0.124,
    "c_a": 0.07167911201635167, "kp_torso": 1434.7583597065905, "kd_torso": 3.0, "kd_torso_slow": 9.967214876576575,
    "kp_knee": 1356.7472989148712, "kd_knee": 2.0, "kd_knee_slow": 13.758368442405587,
    "stance_knee": 0.21267318614408523, "knee_ramp": 10.0, "height_share": 0.0, "hip_height": 0.99,
    "ground_window": 0.3, "kd_hip": 3.0, "air_tol": 0.005, "t_air": 0.3,
    "t_min": 0.26045728851253563, "t_max": 0.38667206549307886, "limit": 400.0, "push_torque": 0.0,
}

#: The most upright gait found so far (issue #23), not yet the default: results/gait_search/stage4.json, the
#: CMA-ES search's best of 60 s walks at 2 and 3 cm on seeds 3000-3047, started from stage 3
#: (results/gait_search/stage3.json: 3 cm, from the stage-2 gait of results/gait_search/upright.json with a
#: push-off), chosen by a rule fixed beforehand on fresh seeds 6000-6099 (docs/walking.md). There it walks
#: 60 s on 98 % at 2 cm and 90 % at 3 cm (the crouched gait 100 % and 82 %), on seeds 200-249 98 %, 84 % and
#: 38 % at 2, 3 and 4 cm (crouched 100, 72, 24 %), with means y0 1.28 m, alpha -0.03, beta 0.16, gamma 0.41 rad,
#: 0.86 m/s on the data set's walk.
UPRIGHT: dict[str, float] = {
    "speed": 0.9, "t_c": 0.27192135792421723, "k0": 0.4740354335846266, "k_s": 0.1980880669113138,
    "tau_v": 0.10465326619735768, "min_step": 0.15905405215036145, "swing_time": 0.11718783609507251,
    "clearance": 0.030041755197307694, "min_clearance": 0.008801396314859069, "rise_fraction": 0.1591776879423069,
    "descend_fraction": 0.7465160921899114, "landing_zone": 0.04, "press": 0.024647495669443065,
    "kp_swing_hip": 349.2639806372586, "kd_swing_hip_slow": 24.197944559894523, "kp_swing_knee": 191.19277612181128,
    "kd_swing_knee_slow": 7.818358717803466, "rate_feedforward": 0.6925128882389133, "alpha_d": -0.032224237314895765,
    "c_a": 0.11298252026953372, "kp_torso": 1495.380519042073, "kd_torso": 3.0, "kd_torso_slow": 8.295397806185587,
    "kp_knee": 1166.7118920676448, "kd_knee": 2.0, "kd_knee_slow": 7.607421755017017,
    "stance_knee": 0.1402268309226374, "knee_ramp": 0.5478134303355839, "height_share": 0.412844426082933,
    "hip_height": 0.9969272027450216, "ground_window": 0.3482131411383717, "kd_hip": 3.0, "air_tol": 0.005,
    "t_air": 0.3, "t_min": 0.16675862994833646, "t_max": 0.5807221034330939, "limit": 400.0,
    "push_torque": 20.81434549214764,
}

#: Named gaits: name -> every gain's value.
GAITS: dict[str, dict[str, float]] = {"crouched": CROUCHED, "upright": UPRIGHT}


_SAMPLE_PERIOD = Interval(gt=0, le=1.0)
# WalkingController's own attributes (what `__reduce__` rebuilds rather than copies)
_OWN = frozenset({"_p", "_terrain", "_gains", "_sample_dt", "compiled", "_lib", "_state", "_points", "_address",
                  "_command", "_out"})


class WalkingController:
    """Callable controller(t, q, qd) -> JointCommand, with its finite-state machine as attributes.

    `stance` is 0 (left) or 1 (right); `steps` counts stance switches; `t_switch` is the time of
    the last switch, s. `sample_dt` must be the simulation's sample period, s (the held damping
    differentiates over it; default `bipedsym.sim.run.SAMPLE_DT`, simulate's default). The terrain
    is read (the swing path clears it); the state is the simulator's (q, qd), nothing is estimated.

    The algorithm (the module docstring) is written once, in C (``bipedsym/csrc/walking.c``); this
    object holds its state, a C struct, and calling it runs one sample of that code. `simulate`
    (compiled backend) runs the same function on the same struct inside its C loop, with no Python
    between samples; `compiled=False` makes simulate call this object once per sample instead (the
    same commands, slower). A subclass is always called from Python: its methods may differ.
    Needs a C compiler on first use, as the compiled simulator does (docs/native.md).
    """

    name = "simbicon-point-foot-swing-path"

    def __init__(self, p: Params, terrain: Terrain, gains: WalkGains | None = None, *, stance: int = 0,
                 sample_dt: float = SAMPLE_DT, compiled: bool = True):
        gains = WalkGains() if gains is None else gains
        for name, value, kind in (("p", p, Params), ("terrain", terrain, Terrain), ("gains", gains, WalkGains)):
            if not isinstance(value, kind):
                how = " (WalkGains.from_mapping builds one from a dict)" if name == "gains" else ""
                raise TypeError(f"{name} must be a bipedsym {kind.__name__}{how}, got {type(value).__name__}")
        # Read-only once built (properties below): the C struct holds them, filled here once.
        self._p, self._terrain, self._gains = p, terrain, gains
        self._sample_dt = _SAMPLE_PERIOD.check("sample_dt", sample_dt, "s", "the simulation's sample period")
        if not isinstance(compiled, bool | np.bool_):
            raise TypeError(f"compiled must be True or False, got {compiled!r}")
        self.compiled = bool(compiled)
        self._lib = compiled_walking.library()
        s = self._state = compiled_walking.state_type()()
        for name in WalkGains.names():
            setattr(s.g, name, float(getattr(gains, name)))
        s.p[:] = p.as_array().tolist()
        s.min_reach_margin, s.max_reach = MIN_REACH_MARGIN, MAX_REACH
        s.sample_dt = self._sample_dt
        self._points = np.ascontiguousarray(terrain.points, dtype=float)  # the struct holds its address
        s.terrain, s.n_points = self._points.ctypes.data, len(self._points)
        self.stance = stance
        self._address = ctypes.addressof(s)
        self._command = np.zeros(N_COMMAND)
        self._out = np.zeros(8)

    @property
    def p(self) -> Params:
        """The robot's parameters (fixed when built: the controller's C state holds them)."""
        return self._p

    @property
    def terrain(self) -> Terrain:
        """The ground the swing path clears (fixed when built)."""
        return self._terrain

    @property
    def gains(self) -> WalkGains:
        """The gains (fixed when built: a new `WalkGains` needs a new controller)."""
        return self._gains

    @property
    def sample_dt(self) -> float:
        """The sample period the held damping differentiates over, s (fixed when built)."""
        return self._sample_dt

    def __reduce__(self):
        # The C struct holds addresses: a copy or a pickle is a new controller with the same machine.
        args = (self._p, self._terrain, self._gains)
        kwargs = {"stance": self.stance, "sample_dt": self._sample_dt, "compiled": self.compiled}
        extra = {k: v for k, v in self.__dict__.items() if k not in _OWN}  # a subclass's own attributes
        return _rebuilt, (type(self), args, kwargs, self.machine_state()), extra or None

    def _set_machine(self, m: dict[str, Any]) -> None:
        """Restore `machine_state()`'s values into the struct (copies and pickles)."""
        s = self._state
        s.stance, s.steps, s.t_switch, s.segment = m["stance"], m["steps"], m["t_switch"], m["segment"]
        step = m["step"]
        s.has_step = step is not None
        s.step_x, s.step_y, frozen, s.step_knee, s.knee_goal = step or (0.0, 0.0, None, 0.0, 0.0)
        s.frozen_set, s.frozen = frozen is not None, 0.0 if frozen is None else frozen
        s.has_vf, s.vf = m["v_filtered"] is not None, m["v_filtered"] or 0.0
        last = m["last_targets"]
        s.has_last = last is not None
        s.last_phi, s.last_gamma = last or (0.0, 0.0)
        s.n_prev = 0 if m["prev"] is None else 1 if m["prev2"] is None else 2
        s.prev[:] = m["prev"] or [0.0] * N_Q
        s.prev2[:] = m["prev2"] or [0.0] * N_Q

    @property
    def stance(self) -> int:
        """The stance leg: 0 (left) or 1 (right)."""
        return int(self._state.stance)

    @stance.setter
    def stance(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value not in (0, 1):
            raise ValueError(f"stance == {value!r}, must be 0 (left) or 1 (right)")
        self._state.stance = int(value)

    @property
    def steps(self) -> int:
        """Stance switches so far (settable, e.g. to 0 to count a continued walk's own)."""
        return int(self._state.steps)

    @steps.setter
    def steps(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
            raise ValueError(f"steps == {value!r}, must be an integer >= 0")
        self._state.steps = int(value)

    @property
    def t_switch(self) -> float:
        """Time of the last stance switch, s (0 before the first); shift it to continue a walk in a run
        whose clock starts at 0 again."""
        return float(self._state.t_switch)

    @t_switch.setter
    def t_switch(self, value: float) -> None:
        self._state.t_switch = Interval().check("t_switch", value, "s")

    def machine_state(self) -> dict[str, Any]:
        """The finite-state machine, JSON-ready: stance, steps, t_switch; `step` the current step's
        swing tip at lift-off (x, y) m, its frozen landing point x m (None until frozen), the
        stance knee at touch-down and its goal for the step, rad; the filtered speed m/s, the
        last swing targets (phi, gamma) rad, the terrain segment last looked up, and q (7,) one and
        two samples ago (None until seen). Equal machines give equal commands from equal states.
        `step` is None before the first sample."""
        s = self._state
        return {
            "stance": self.stance, "steps": self.steps, "t_switch": self.t_switch,
            "step": [s.step_x, s.step_y, s.frozen if s.frozen_set else None, s.step_knee, s.knee_goal]
            if s.has_step else None,
            "v_filtered": s.vf if s.has_vf else None,
            "last_targets": [s.last_phi, s.last_gamma] if s.has_last else None,
            "segment": int(s.segment),
            "prev": list(s.prev) if s.n_prev >= 1 else None, "prev2": list(s.prev2) if s.n_prev >= 2 else None,
        }

    def begin_step(self, lift_off: tuple[float, float], stance_knee: float,
                   stance_tip: tuple[float, float] | None = None) -> None:
        """Start a step as a stance switch does: the swing tip lifts off at `lift_off` (x, y) m, the
        stance knee landed at `stance_knee` rad, the stance tip stands at `stance_tip` (x, y) m, from
        which the stance knee's goal is computed as a switch computes it (needed when the gains'
        height_share > 0; otherwise the goal is the gain stance_knee); the landing point is not
        frozen yet."""
        point = np.asarray(lift_off, dtype=float)
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"lift_off == {lift_off!r}, must be a finite point (x, y), m")
        knee = Interval().check("stance_knee", stance_knee, "rad")
        s = self._state
        s.has_step, s.frozen_set, s.frozen, s.has_last = 1, 0, 0.0, 0
        s.step_x, s.step_y = point.tolist()
        if stance_tip is None:
            if self._gains.height_share > 0:
                raise ValueError("begin_step: with height_share > 0 the stance knee's goal follows the ground: give "
                                 "stance_tip (x, y), m")
            goal = self._gains.stance_knee
        else:
            tip = np.asarray(stance_tip, dtype=float)
            if tip.shape != (2,) or not np.all(np.isfinite(tip)):
                raise ValueError(f"stance_tip == {stance_tip!r}, must be a finite point (x, y), m")
            goal = self._lib.walk_knee_goal(self._address, *tip.tolist())
        s.step_knee, s.knee_goal = knee, goal

    def swing_path(self, phase: float, hip: tuple, tips: list, com: float, v: float) -> tuple[float, float, float]:
        """The swing tip's planned point (x, y) at this phase of the step and the landing point x, m.

        phase: s since the step began; hip: (x, y) m; tips: [xL, yL, xR, yR] m; com: x m; v: filtered
        COM speed m/s. Not pure: once the descent begins the landing point is frozen for the rest of
        the step, as within a sample. Needs a step begun (a sample taken, or `begin_step`)."""
        if not self._state.has_step:
            raise RuntimeError("swing_path needs a step: call the controller once, or begin_step")
        hip_a, tips_a = np.array(hip, dtype=float), np.array(tips, dtype=float)
        if hip_a.shape != (2,) or tips_a.shape != (4,):
            raise ValueError(f"swing_path needs hip (2,) and tips (4,), got {hip_a.shape} and {tips_a.shape}")
        out = self._out
        self._lib.walk_swing_path(self._address, float(phase), hip_a.ctypes.data, tips_a.ctypes.data, float(com),
                                  float(v), out.ctypes.data)
        return float(out[0]), float(out[1]), float(out[2])

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> JointCommand:
        qa = np.ascontiguousarray(q, dtype=float)
        qda = np.ascontiguousarray(qd, dtype=float)
        if qa.shape != (N_Q,) or qda.shape != (N_Q,):
            raise ValueError(f"WalkingController needs q and qd of shape ({N_Q},), got {qa.shape} and {qda.shape}")
        c = self._command
        self._lib.walk_control(self._address, float(t), qa.ctypes.data, qda.ctypes.data, c.ctypes.data)
        v = c.tolist()
        # A non-finite target or feedforward (the C code's nonzero return) is refused here, by name.
        return JointCommand(v[COMMAND["target"]], v[COMMAND["kp"]], v[COMMAND["kd"]], v[COMMAND["feedforward"]],
                            self._gains.limit)

    def compiled_controller(self) -> CompiledController | None:
        """This controller for simulate's compiled loop (a `bipedsym.sim.compiled.CompiledController`
        on this object's own state), or None for the per-sample Python path: `compiled=False`, or a
        subclass."""
        if not self.compiled or type(self) is not WalkingController:
            return None
        from bipedsym.sim.compiled import CompiledController

        function = ctypes.cast(self._lib.walk_control, ctypes.c_void_p).value
        assert function is not None
        return CompiledController(function, self._address, lambda: None, keep=self)

    def describe(self) -> dict:
        """Name, the named gait its gains are (`WalkGains.gait`, or None) and the gains, JSON-ready
        (recorded in a data set's metadata)."""
        return {"name": self.name, "gait": self.gains.gait(), "gains": self.gains.as_dict()}


def _rebuilt(kind: type, args: tuple, kwargs: dict, machine: dict) -> WalkingController:
    """A controller like the one `__reduce__` was called on: the same settings and machine."""
    c = kind(*args, **kwargs)
    c._set_machine(machine)
    return c


def start_state(p: Params, terrain: Terrain, *, lead: float = 0.04, alpha: float = 0.05, back: float = 0.35,
                knee: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """A standing start for `WalkingController` (left leg stance): at rest, the centre of mass `lead`
    m ahead of the left tip, the right thigh `back` rad behind the torso line with its knee bent so
    both tips are level, both 1 mm above the terrain. Lengths m, angles rad, each a finite number."""
    from bipedsym import model

    for name, value in (("lead", lead), ("alpha", alpha), ("back", back), ("knee", knee)):
        Interval().check(name, value, "m" if name == "lead" else "rad")

    # A grid search, all at once: per stance-hip angle phi (601), the right knee (211 values) that
    # brings the right tip level with the left one; then the phi whose centre of mass leads the left
    # tip by closest to `lead` (the first such, as a loop over phi would keep it).
    knees = np.linspace(0.15, 1.2, 211)
    phis = np.linspace(-0.4, 0.2, 601)
    Q = np.zeros((len(phis), 7))
    Q[:, 1], Q[:, 2], Q[:, 3], Q[:, 4], Q[:, 5] = 1.0, alpha, phis + alpha, alpha - back, knee
    left_y = model.foot_positions(Q, p)[:, 1]
    QK = np.repeat(Q[:, None, :], len(knees), 1)
    QK[:, :, 6] = knees
    Q[:, 6] = knees[np.argmin(np.abs(model.foot_positions(QK, p)[:, :, 3] - left_y[:, None]), axis=1)]
    d = model.center_of_mass(Q, p)[:, 0] - model.foot_positions(Q, p)[:, 0]
    q = Q[int(np.argmin(np.abs(d - lead)))].copy()
    tips = model.foot_positions(q, p)
    q[1] += 0.001 - min(tips[1] - terrain.height_at(tips[0]), tips[3] - terrain.height_at(tips[2]))
    return q, np.zeros(7)
