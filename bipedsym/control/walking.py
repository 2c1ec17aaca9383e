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
* stance knee: held near its touch-down angle, drifting towards `stance_knee` by a tenth of the gap
  per second of the step (KNEE_DRIFT_S); straightening it within the step, let alone a step change,
  pushes the body off the ground in mid-stance, the main cause of falls on rough ground;
* moment limits on every joint.

Angles: the thigh's world-frame forward angle is beta - alpha (paper's Fig. 1: beta is relative to
the torso, alpha the torso lean); the knee flexion gamma puts the knee in front of the hip-tip line.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np

from bipedsym._settings import Interval, Settings, quantity
from bipedsym.model.kinematics import SampleKinematics, leg_ik
from bipedsym.model.params import Params
from bipedsym.sim.ground import Terrain
from bipedsym.sim.run import SAMPLE_DT, JointCommand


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

#: The stance knee's target moves from its touch-down angle to `WalkGains.stance_knee` over this many
#: seconds of the step, s: 10 s, so within a step (at most t_max + t_air) it keeps about the angle it
#: landed with. It was the gain `knee_ramp`, 0.45 s from the search, set to 10 s by hand (f9856e2);
#: straightening the knee that fast made the body hop in mid-stance on rough ground.
KNEE_DRIFT_S = 10.0

#: Gains earlier versions had, now fixed: name -> the value they are fixed at (`WalkGains.from_mapping`).
RETIRED = {"knee_ramp": KNEE_DRIFT_S}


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

    Where the defaults come from: the values with 16 digits are the best candidate of the random
    search of scripts/search_gains.py, committed with them and the controller in c5e5859 (each
    candidate multiplies 1-3 gains by a log-normal factor, sigma 0.15; score: the share of 60 s
    walked minus half the speed error): a stage on flat ground, then the data-set terrain of seeds
    100-107 at 2 cm final roughness (``--seeds 100-107 --amplitude 0.02``); the flat stage's
    settings, the random seeds and the budgets were not recorded. Then by hand (f9856e2): k0 0.58 ->
    0.545, and the stance-knee drift that is now KNEE_DRIFT_S. The round values are the search's
    hand-set starting values: speed, limit, air_tol, t_air and the in-loop kd_hip, kd_torso, kd_knee
    are not searched (the script's FIXED); clearance, descend_fraction, landing_zone, alpha_d were,
    and the search kept them. A later stage at 2.5 cm over seeds 100-111 improved its own seeds, not
    held-out ones, and was not kept. Rounded, the 16-digit values would change the walk: they stay
    as found.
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
    stance_knee: float = quantity(0.21267318614408523, "rad", "stance knee flexion it drifts to (KNEE_DRIFT_S)",
                                  ge=0, le=2.0)
    kd_hip: float = quantity(3.0, "N m s/rad", "in-loop damping of the swing hip", **_KD)
    # stance switching
    air_tol: float = quantity(0.005, "m", "at t_max, switch only if the swing tip is within this height of the "
                              "ground", **_DISTANCE)
    t_air: float = quantity(0.3, "s", "switch anyway this long after t_max", ge=0, le=10.0)
    t_min: float = quantity(0.26045728851253563, "s", "minimum step time", **_TIME)
    t_max: float = quantity(0.38667206549307886, "s", "step time after which the stance may switch in the air",
                            **_TIME)
    limit: float = quantity(400.0, "N m", "moment limit on every joint", gt=0, le=1.0e4)

    what = "controller gain"
    order = (("t_min", "t_max", "the minimum step time cannot exceed the maximum"),)

    @classmethod
    def from_mapping(cls, values: Mapping) -> WalkGains:
        """Build from a mapping (a settings table, a walk.json's recorded gains), refusing unknown
        keys by name. A retired gain (`RETIRED`) is accepted at the value it was fixed at, so gains
        that earlier versions recorded still load; at any other value it is refused."""
        values = dict(values)
        for name, fixed in RETIRED.items():
            if name in values:
                value = values.pop(name)
                if value != fixed:
                    raise ValueError(f"WalkGains.{name} == {value!r} is no longer a gain: it is fixed at {fixed!r} "
                                     f"(bipedsym.control.walking.RETIRED)")
        return super().from_mapping(values)


_SAMPLE_PERIOD = Interval(gt=0, le=1.0)


class WalkingController:
    """Callable controller(t, q, qd) -> JointCommand, with its finite-state machine as attributes.

    `stance` is 0 (left) or 1 (right); `steps` counts stance switches. `sample_dt` must be the
    simulation's sample period, s (the held damping differentiates over it; default
    `bipedsym.sim.run.SAMPLE_DT`, simulate's default). The terrain is read (the swing path clears
    it); the state is the simulator's (q, qd), nothing is estimated.

    This class is the readable reference. `simulate` (compiled backend, one robot) runs the same
    logic compiled to C instead (`bipedsym.control.compiled_walking`, the same operations in the
    same order: the same bits, tests/test_compiled_controller.py), controller and samples in one C
    loop; the state machine is copied in before the run and back after it, so the attributes read
    the same either way. `compiled=False` keeps the Python path (this `__call__`, once per sample);
    so does a subclass, whose methods the C code would not know.
    """

    name = "simbicon-point-foot-swing-path"

    def __init__(self, p: Params, terrain: Terrain, gains: WalkGains | None = None, *, stance: int = 0,
                 sample_dt: float = SAMPLE_DT, compiled: bool = True):
        gains = WalkGains() if gains is None else gains
        for name, value, kind in (("p", p, Params), ("terrain", terrain, Terrain), ("gains", gains, WalkGains)):
            if not isinstance(value, kind):
                how = " (WalkGains.from_mapping builds one from a dict)" if name == "gains" else ""
                raise TypeError(f"{name} must be a bipedsym {kind.__name__}{how}, got {type(value).__name__}")
        if isinstance(stance, bool) or not isinstance(stance, int | np.integer) or stance not in (0, 1):
            raise ValueError(f"stance == {stance!r}, must be 0 (left) or 1 (right)")
        self.p, self.terrain, self.gains = p, terrain, gains
        self.sample_dt = _SAMPLE_PERIOD.check("sample_dt", sample_dt, "s", "the simulation's sample period")
        if not isinstance(compiled, bool | np.bool_):
            raise TypeError(f"compiled must be True or False, got {compiled!r}")
        self.compiled = bool(compiled)
        self.stance = int(stance)
        self.t_switch = 0.0
        self.steps = 0
        self._prev: list[float] | None = None  # q one and two samples ago
        self._prev2: list[float] | None = None
        # per step: swing tip at lift-off (x, y), frozen landing point (None until frozen), stance knee at touch-down
        self._step: list[Any] | None = None
        self._v_filtered: float | None = None
        self._last_targets: tuple[float, float] | None = None  # swing (phi, gamma) of the previous sample
        pts = terrain.points
        self._tx, self._ty = pts[:, 0].tolist(), pts[:, 1].tolist()
        self._segment = 0
        # Tips, hip and centre of mass in float math (the generated functions cost ~80 us a sample);
        # the bound method, which calls faster than the instance.
        self._kinematics = SampleKinematics(p).__call__

    def _height(self, x: float) -> float:
        """Terrain height at x, m: Terrain.height_at's bits (tests/test_ground.py), from cached lists
        and the last segment used."""
        tx, ty = self._tx, self._ty
        i = self._segment
        if not (tx[i] <= x < tx[i + 1]):  # the tips stay on a segment for many samples
            i = self._segment = self.terrain.segment_index(x)
        x0, y0 = tx[i], ty[i]
        # `bipedsym.sim.ground.line_height` written out: called 4 times a sample, a call costs ~1 % of a walk
        return y0 + (ty[i + 1] - y0) * (x - x0) / (tx[i + 1] - x0)

    def _max_height(self, a: float, b: float) -> float:
        """Highest terrain point over [a, b] (the polyline's maximum: its ends or the vertices inside)."""
        tx, ty = self._tx, self._ty
        h = max(self._height(a), self._height(b))
        i = bisect.bisect_right(tx, a)
        j = bisect.bisect_left(tx, b)
        for k in range(i, min(j, len(ty))):
            if ty[k] > h:
                h = ty[k]
        return h

    def swing_path(self, phase: float, hip: tuple, tips: list, com: float, v: float) -> tuple[float, float, float]:
        """The swing tip's planned point (x, y) at this phase of the step and the landing point x, m.

        phase: s since the step began; hip: (x, y) m; tips: [xL, yL, xR, yR] m; com: x m; v: filtered
        COM speed m/s. Not pure: once the descent begins the landing point is frozen for the rest of
        the step (so call it once per sample, as `__call__` does)."""
        g = self.gains
        s, w = self.stance, 1 - self.stance
        x_tip = tips[2 * w]
        u = min(phase / g.swing_time, 1.0)
        assert self._step is not None  # set at every stance switch, before the first swing sample
        x_lo, y_lo, frozen, _ = self._step
        if frozen is not None:
            x_land = frozen
        else:
            # Below the capture point (k < 1) the body passes over the new stance tip; 0.45 m ahead of
            # the hip is about what a 1 m leg reaches from ~0.95 m height.
            k = min(max(g.k0 + g.k_s * (v - g.speed), 0.0), 0.9)
            x_land = min(com + g.t_c * v * k, hip[0] + 0.45)
            if x_land < tips[2 * s] + g.min_step:
                u = min(u, g.descend_fraction)  # too slow to vault over this step: hover, the body comes forward
                x_land = tips[2 * s] + g.min_step
            elif u >= g.descend_fraction:
                self._step[2] = x_land
        su = u * u * (3 - 2 * u)
        x_d = x_lo + (x_land - x_lo) * su
        y_land = self._height(x_land)
        a, b = min(x_tip, x_d), x_land - g.landing_zone
        obstacle = self._max_height(a, b) if b > a else -math.inf
        top = max(obstacle, y_land, y_lo) + g.clearance
        r = min(u / g.rise_fraction, 1.0)
        y_d = y_lo + (top - y_lo) * r * r * (3 - 2 * r)
        if u > g.descend_fraction:
            f = (u - g.descend_fraction) / (1 - g.descend_fraction)
            y_d += (y_land - g.press - y_d) * f * f * (3 - 2 * f)
        if obstacle > -math.inf:
            y_d = max(y_d, obstacle + g.min_clearance)
        return x_d, y_d, x_land

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> JointCommand:
        g = self.gains
        qv: list[float] = q.tolist()
        qdv: list[float] = qd.tolist()
        # Rates for the held (slow) damping: a difference over the last two samples, which has no
        # gain at the sample rate's Nyquist frequency, so the light joint directions (which settle
        # within a sample to the held moment) cannot feed a period-2 oscillation.
        prev = self._prev2 or self._prev
        if prev is None:
            rate = qdv
        else:
            inv = 1.0 / (self.sample_dt * (2 if self._prev2 else 1))
            rate = [(a - b) * inv for a, b in zip(qv, prev, strict=True)]
        self._prev2, self._prev = self._prev, qv
        tips, hip, com, v = self._kinematics(qv, qdv)
        vf = self._v_filtered
        vf = v if vf is None else vf + (v - vf) * min(self.sample_dt / g.tau_v, 1.0)
        self._v_filtered = vf
        phase = t - self.t_switch
        s = self.stance
        w = 1 - s
        # Stance switch: the swing tip is on the ground, ahead of the stance tip, after t_min.
        swing_x = tips[2 * w]
        gap = tips[2 * w + 1] - self._height(swing_x)
        landed = phase > g.t_min and swing_x > tips[2 * s] and gap <= 0.0
        late = phase > g.t_max and (gap <= g.air_tol or phase > g.t_max + g.t_air)
        if landed or late:
            s, w = w, s
            self.stance = s
            self.t_switch, phase = t, 0.0
            self.steps += 1
        if landed or late or self._step is None:
            self._step = [tips[2 * w], tips[2 * w + 1], None, qv[5 + s]]
            self._last_targets = None
        alpha, alpha_rate = qv[2], rate[2]
        hs, hw, ks, kw = 3 + s, 3 + w, 5 + s, 5 + w  # indices in q
        lim = g.limit
        target = [0.0] * 4
        kp = [0.0] * 4
        kd = [0.0] * 4
        ff = [0.0] * 4

        # Swing leg: hip and knee targets that put the tip on its planned path, the targets'
        # rates (differenced over the sample) fed forward to the held damping.
        x_d, y_d, _ = self.swing_path(phase, hip, tips, com, vf)
        phi, gamma = leg_ik(x_d - hip[0], y_d - hip[1], self.p.l1, self.p.l2)
        last = self._last_targets
        phi_rate, gamma_rate = (0.0, 0.0) if last is None else ((phi - last[0]) / self.sample_dt,
                                                                 (gamma - last[1]) / self.sample_dt)
        self._last_targets = (phi, gamma)
        target[w], kp[w], kd[w] = phi + alpha, g.kp_swing_hip, g.kd_hip
        ff[w] = -g.kd_swing_hip_slow * (rate[hw] - alpha_rate - g.rate_feedforward * phi_rate)
        m_swing = g.kp_swing_hip * (target[w] - qv[hw]) - g.kd_hip * qdv[hw] + ff[w]
        target[2 + w], kp[2 + w], kd[2 + w] = gamma, g.kp_swing_knee, g.kd_knee
        ff[2 + w] = -g.kd_swing_knee_slow * (rate[kw] - g.rate_feedforward * gamma_rate)
        # Stance hip carries the torso: PD on its world pitch, minus the swing hip's reaction.
        alpha_t = g.alpha_d + g.c_a * (g.speed - v)
        target[s], kp[s], kd[s] = qv[hs] - alpha + alpha_t, g.kp_torso, g.kd_torso
        ff[s] = -g.kd_torso_slow * alpha_rate - min(max(m_swing, -lim), lim)
        # Stance knee: held near its touch-down angle (drifting to stance_knee over KNEE_DRIFT_S).
        ramp = max(0.0, 1.0 - phase / KNEE_DRIFT_S)
        target[2 + s] = g.stance_knee + (self._step[3] - g.stance_knee) * ramp
        kp[2 + s], kd[2 + s] = g.kp_knee, g.kd_knee
        ff[2 + s] = -g.kd_knee_slow * rate[ks]
        return JointCommand(target, kp, kd, ff, lim)

    def compiled_controller(self):
        """This controller as C code for simulate's compiled loop, with its current state (a
        `bipedsym.sim.compiled.CompiledController`, whose `finish()` copies the state back), or None
        for the Python path: `compiled=False`, or a subclass."""
        if not self.compiled or type(self) is not WalkingController:
            return None
        from bipedsym.control.compiled_walking import CompiledWalking
        from bipedsym.sim.compiled import CompiledController

        c = CompiledWalking(self)
        return CompiledController(c.function, c.state, lambda: c.store(self), keep=c)

    def describe(self) -> dict:
        """Name and gains, JSON-ready (recorded in a data set's metadata)."""
        return {"name": self.name, "gains": self.gains.as_dict()}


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
