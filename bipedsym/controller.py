"""A SIMBICON-style walking controller for the point-foot biped (Yin, Loken & van de Panne, 2007).

Only the four joint moments act; the feet are points. Each sample the controller decides, per joint,
a PD law that the simulator evaluates at every integration step (`JointCommand`):

* finite-state machine: the stance leg switches when the swing tip touches the ground after a
  minimum step time `t_min` while ahead of the stance tip (or at `t_max`);
* swing hip: PD toward a *world-frame* thigh angle theta_d + c_d d + c_v v + c_s (v - speed),
  where d and v are the centre of mass's horizontal position and velocity relative to the stance
  tip (foot placement, SIMBICON's balance feedback; c_s regulates the speed toward `speed`);
* stance hip: PD that holds the torso's world pitch alpha at alpha_d + c_a (speed - v) (leaning
  forward when too slow); the swing hip's moment on the torso is subtracted, as in SIMBICON;
* knees: stance knee nearly straight (`stance_knee`); swing knee flexed (`swing_knee`) during the
  first `flex_fraction` of `t_min`, then extended to `late_knee` for touch-down, plus extra flexion
  `clearance_gain` per metre of terrain rise (the highest ground in the `look_ahead` metres in
  front of the swing tip, above the stance tip) and, in early swing, `clear_gain` per metre the
  swing tip is below `clear_height` over that highest ground (terrain-aware clearance);
* moment limits on every joint.

Angles: the thigh's world-frame forward angle is beta - alpha (paper's Fig. 1: beta is relative to
the torso, alpha the torso lean).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from bipedsym.ground import Terrain
from bipedsym.params import Params
from bipedsym.simulate import JointCommand


@dataclass(frozen=True, kw_only=True)
class WalkGains:
    """Gains of `WalkingController` (SI units: rad, N m/rad, N m s/rad, s, m/s).

    Each PD law has an in-loop part (kp, kd: evaluated every integration step) and a slow damping
    part (kd_*_slow) on rates measured over the last sample and held for the next: the point-mass
    links leave some joint directions with ~1e-3 kg m^2 of inertia, which caps the in-loop kd at a
    few N m s/rad (kd dt / I < 2.8 for RK4), far below what damps the heavy links.
    """

    speed: float = 0.9  # target walking speed
    theta_d: float = 0.2853  # swing thigh world angle target (forward), rad
    c_d: float = 0.5251253877543653  # foot-placement feedback on COM distance ahead of the stance tip
    c_v: float = 0.0896  # foot-placement feedback on COM velocity
    c_s: float = 0.1042  # speed regulation on the swing target, rad per m/s of speed error
    alpha_d: float = 0.124  # torso lean target, rad
    c_a: float = 0.0484  # torso lean per m/s of speed deficit, rad s/m
    kp_hip: float = 316.4236
    kd_hip: float = 3.0
    kd_hip_slow: float = 27.5025
    kp_torso: float = 1434.7583597065905
    kd_torso: float = 3.0
    kd_torso_slow: float = 9.861646891039477
    kp_knee: float = 908.861  # stance knee
    kd_knee: float = 2.0
    kd_knee_slow: float = 17.3299
    kp_swing_knee: float = 150.0
    kd_swing_knee_slow: float = 10.755646144532308
    stance_knee: float = 0.2
    swing_knee: float = 0.9784264158567653  # early-swing knee flexion, rad
    late_knee: float = 0.3  # knee flexion before touch-down, rad
    flex_fraction: float = 0.6037  # part of the minimum step time with the knee flexed
    air_tol: float = 0.005  # at t_max, switch only if the swing tip is within this height of the ground, m
    t_air: float = 0.3  # ...or after this much longer, s
    clearance_gain: float = 2.1735408252089496  # extra knee flexion per metre of terrain rise ahead, rad/m
    look_ahead: float = 0.4  # how far ahead of the swing tip the terrain is looked at, m
    clear_height: float = 0.05  # wanted swing-tip height above the highest ground ahead, m
    clear_gain: float = 8.0  # extra early-swing knee flexion per metre of missing tip height, rad/m
    t_min: float = 0.2558046007091812  # minimum step time, s
    t_max: float = 0.5996
    limit: float = 400.0  # moment limit, N m

    @classmethod
    def from_mapping(cls, values) -> WalkGains:
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"unknown controller gain(s) {unknown}; allowed: {names}")
        return cls(**values)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


class WalkingController:
    """Callable controller(t, q, qd) -> JointCommand, with its finite-state machine as attributes.

    `stance` is 0 (left) or 1 (right); `steps` counts stance switches. `sample_dt` must be the
    simulation's sample period (the slow damping differentiates over it).
    """

    name = "simbicon-point-foot"

    def __init__(self, p: Params, terrain: Terrain, gains: WalkGains | None = None, *, stance: int = 0,
                 sample_dt: float = 0.005):
        self.p, self.terrain, self.gains = p, terrain, gains or WalkGains()
        self.sample_dt = sample_dt
        self.stance = stance
        self.t_switch = 0.0
        self.steps = 0
        self._prev = None
        self._prev2 = None
        pts = terrain.points
        self._tx, self._ty = pts[:, 0].tolist(), pts[:, 1].tolist()
        m = p.m0 + 2 * (p.m1 + p.m2)
        self._w = (p.m0 / m, p.m1 / m, p.m2 / m)

    def _height(self, x: float) -> float:
        """Terrain height at x (scalar, from cached lists: cheaper than Terrain.height_at)."""
        tx, ty = self._tx, self._ty
        i = min(max(bisect.bisect_right(tx, x) - 1, 0), len(tx) - 2)
        x0, x1 = tx[i], tx[i + 1]
        return ty[i] + (ty[i + 1] - ty[i]) * (x - x0) / (x1 - x0)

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

    def _kinematics(self, q, qd):
        """Tips [xL, yL, xR, yR] and the COM's horizontal position and velocity (scalar math)."""
        p = self.p
        w0, w1, w2 = self._w
        x0, y0, a = q[0], q[1], q[2]
        xd0, ad = qd[0], qd[2]
        sa, ca = math.sin(a), math.cos(a)
        hx, hy = x0 - p.r0 * sa, y0 - p.r0 * ca
        hxd = xd0 - p.r0 * ca * ad
        com, comd = w0 * x0, w0 * xd0
        tips = []
        for j in (0, 1):
            th = a - q[3 + j]
            ts = th + q[5 + j]
            thd = ad - qd[3 + j]
            tsd = thd + qd[5 + j]
            st, ct, ss, cs = math.sin(th), math.cos(th), math.sin(ts), math.cos(ts)
            kx, ky = hx - p.l1 * st, hy - p.l1 * ct
            kxd = hxd - p.l1 * ct * thd
            tips += [kx - p.l2 * ss, ky - p.l2 * cs]
            com += w1 * (hx - p.r1 * st) + w2 * (kx - p.r2 * ss)
            comd += w1 * (hxd - p.r1 * ct * thd) + w2 * (kxd - p.r2 * cs * tsd)
        return tips, com, comd

    def __call__(self, t: float, q: np.ndarray, qd: np.ndarray) -> JointCommand:
        g = self.gains
        q = q.tolist()
        qd = qd.tolist()
        # Rates for the held (slow) damping: a difference over the last two samples, which has no
        # gain at the sample rate's Nyquist frequency, so the light joint directions (which settle
        # within a sample to the held moment) cannot feed a period-2 oscillation.
        prev = self._prev2 or self._prev
        if prev is None:
            rate = qd
        else:
            inv = 1.0 / (self.sample_dt * (2 if self._prev2 else 1))
            rate = [(a - b) * inv for a, b in zip(q, prev, strict=True)]
        self._prev2, self._prev = self._prev, q
        tips, com, v = self._kinematics(q, qd)
        phase = t - self.t_switch
        s = self.stance
        w = 1 - s
        height = self._height
        # Stance switch: the swing tip is on the ground, ahead of the stance tip, after t_min.
        swing_x, swing_y = tips[2 * w], tips[2 * w + 1]
        gap = swing_y - height(swing_x)
        landed = phase > g.t_min and swing_x > tips[2 * s] and gap <= 0.0
        late = phase > g.t_max and (gap <= g.air_tol or phase > g.t_max + g.t_air)
        if landed or late:
            s, w = w, s
            self.stance = s
            self.t_switch, phase = t, 0.0
            self.steps += 1
            swing_x = tips[2 * w]
        d = com - tips[2 * s]
        alpha, alpha_rate = q[2], rate[2]
        hs, hw, ks, kw = 3 + s, 3 + w, 5 + s, 5 + w  # indices in q
        lim = g.limit
        target = [0.0] * 4
        kp = [0.0] * 4
        kd = [0.0] * 4
        ff = [0.0] * 4

        # Swing hip: world-frame thigh angle beta - alpha, with SIMBICON's balance feedback.
        theta = g.theta_d + g.c_d * d + g.c_v * v + g.c_s * (v - g.speed)
        target[w] = theta + alpha
        kp[w], kd[w] = g.kp_hip, g.kd_hip
        ff[w] = -g.kd_hip_slow * (rate[hw] - alpha_rate)
        m_swing = g.kp_hip * (target[w] - q[hw]) - g.kd_hip * qd[hw] + ff[w]
        # Stance hip carries the torso: PD on its world pitch, minus the swing hip's reaction.
        alpha_t = g.alpha_d + g.c_a * (g.speed - v)
        target[s] = q[hs] - alpha + alpha_t
        kp[s], kd[s] = g.kp_torso, g.kd_torso
        ff[s] = -g.kd_torso_slow * alpha_rate - min(max(m_swing, -lim), lim)
        # Knees: stance nearly straight; swing flexed early, more where the ground ahead rises.
        top = self._max_height(swing_x, swing_x + g.look_ahead)
        lift = g.clearance_gain * max(top - height(tips[2 * s]), 0.0)
        target[2 + s], kp[2 + s], kd[2 + s] = g.stance_knee, g.kp_knee, g.kd_knee
        ff[2 + s] = -g.kd_knee_slow * rate[ks]
        if phase < g.flex_fraction * g.t_min:
            # Early swing: flexed, more while the tip is lower than clear_height over the ground ahead.
            miss = top + g.clear_height - tips[2 * w + 1]
            target[2 + w] = g.swing_knee + lift + g.clear_gain * max(miss, 0.0)
        else:
            target[2 + w] = g.late_knee + lift
        kp[2 + w], kd[2 + w] = g.kp_swing_knee, g.kd_knee
        ff[2 + w] = -g.kd_swing_knee_slow * rate[kw]
        return JointCommand(target, kp, kd, ff, lim)

    def describe(self) -> dict:
        return {"name": self.name, "gains": self.gains.as_dict()}


def start_state(p: Params, terrain: Terrain, *, lead: float = 0.04, alpha: float = 0.05, back: float = 0.35,
                knee: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """A standing start for `WalkingController` (left leg stance): at rest, the centre of mass `lead`
    m ahead of the left tip, the right thigh `back` rad behind the torso line with its knee bent so
    both tips are level, both 1 mm above the terrain."""
    from bipedsym import model

    best = None
    knees = np.linspace(0.15, 1.2, 211)
    for phi in np.linspace(-0.4, 0.2, 601):
        q = np.array([0.0, 1.0, alpha, phi + alpha, alpha - back, knee, 0.0])
        left_y = model.foot_positions(q, p)[1]
        qs = np.repeat(q[None], len(knees), 0)
        qs[:, 6] = knees
        q[6] = knees[int(np.argmin(np.abs(model.foot_positions(qs, p)[:, 3] - left_y)))]
        d = model.center_of_mass(q, p)[0] - model.foot_positions(q, p)[0]
        if best is None or abs(d - lead) < best[0]:
            best = (abs(d - lead), q)
    q = best[1]
    tips = model.foot_positions(q, p)
    q[1] += 0.001 - min(tips[1] - terrain.height_at(tips[0]), tips[3] - terrain.height_at(tips[2]))
    return q, np.zeros(7)
