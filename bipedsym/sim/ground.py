"""The paper's ground: a polyline surface and the spring-damper contact law of its Eqs. 5-8.

Terrain
    Points (x, y) joined by straight lines (Fig. 2), x strictly increasing; beyond the first and
    last point the end segments extend as straight lines.

Contact law, per leg tip, in the frame of the segment under the tip (x' along the segment, y'
its outward normal; origin at the segment's left point, as in Fig. 2):

    F_n = max(0, -k_y y' - b_y y'_dot)                (Eq. 5, clipped: the ground never pulls)
    F_t = -k_x (x' - x'_0) - b_x x'_dot               (Eq. 6, static friction: a spring to the anchor)
    if |F_t| > mu_s F_n:                              (Eq. 7)
        F_t = mu_k F_n sign(F_t), and the anchor follows the tip   (Eq. 8, sliding)

Only a penetrating tip (y' < 0) feels a force. The anchor x'_0 is stored as the world point on the
surface where the tip touched down (so it survives the tip crossing into the next segment); lifting
off releases it. Contact state is explicit: `touching`, `anchor` per tip.

The law is written once on an `ops` namespace (NumPy or CasADi), so the readable reference path
and the compiled path evaluate the same formulas.

Stable step: a tip's lightest effective mass m_e is about 0.4 kg with the default point-mass robot.
An explicit step dt needs dt sqrt(k/m_e) and dt b/m_e well inside the integrator's stability region
(RK4: about 2.8 on both axes; semi-implicit Euler: 2 for the spring): k = 1e5 N/m, b = 1e3 N s/m
give 0.25 and 1.25 at dt = 0.5 ms. Damping above roughly 2e3 N s/m at 0.5 ms, or stiffer springs,
need a smaller step (or the optional link inertias, which raise m_e). `simulate` checks this before
a run (`check_step`, with m_e from `lightest_tip_mass`): a spring beyond the limit is refused,
damping beyond it warned of, each naming the limit, the step that fixes it and the softer ground.
"""

from __future__ import annotations

import bisect
import functools
import math
import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from bipedsym._settings import Interval, Settings, quantity, real_array
from bipedsym.model.params import Params
from bipedsym.sim.integrators import INTEGRATORS, damper_limit, largest_stable_step, spring_limit, stable

#: Points of the terrain window handed to one integration sample per tip (WINDOW - 1 segments).
WINDOW = 8


def line_height(x, x0, y0, x1, y1):
    """Height at abscissa x of the line through (x0, y0) and (x1, y1), m: the terrain's height,
    written once. `Terrain.height` (arrays), `Terrain.height_at` and the run's fall check evaluate it
    on the segment under x; the C code repeats its operations in csrc/terrain.h (the controller's hottest
    line); tests/test_ground.py checks that all give the same bits."""
    return y0 + (y1 - y0) * (x - x0) / (x1 - x0)


def segment_indices(points: np.ndarray, x: ArrayLike) -> np.ndarray:
    """The segment under each abscissa of `x` (any shape, m) of the polyline `points` (m, 2): the last
    i with points[i, 0] <= x, clipped to the segments there are (`Terrain.segment_index` for arrays;
    `Terrain.height` and the learned models' tip inputs look up the ground through it)."""
    return np.clip(np.searchsorted(points[:, 0], x, side="right") - 1, 0, len(points) - 2)


def surface_height(points: np.ndarray, x: ArrayLike):
    """Height of the polyline `points` (m, 2), m, above each abscissa of `x` (any shape, m): `line_height`
    on the segment under it (`segment_indices`; the end segments extend), of x's shape (a NumPy scalar
    for a scalar x). `Terrain.height` for a terrain's points."""
    return surface_height_and_slope(points, x, slope=False)[0]


def surface_height_and_slope(points: np.ndarray, x: ArrayLike, *, slope: bool = True):
    """(height, slope): `surface_height` of each abscissa of `x` (any shape, m) on the polyline
    `points` (m, 2), m, and the slope dy/dx (-) of the segment under it, (y1 - y0) / (x1 - x0), both of
    x's shape; with ``slope=False`` the slope is None (not computed)."""
    i = segment_indices(points, x)
    x0, y0, x1, y1 = points[i, 0], points[i, 1], points[i + 1, 0], points[i + 1, 1]
    return line_height(x, x0, y0, x1, y1), ((y1 - y0) / (x1 - x0) if slope else None)


#: Stiffer or more damped ground than this is a unit slip (N/mm for N/m), not a ground: a steel
#: contact carrying the 52 kg robot is about 1e8-1e9 N/m. A friction coefficient of 10 never slides.
MAX_STIFFNESS, MAX_DAMPING, MAX_FRICTION = 1.0e9, 1.0e6, 10.0


@dataclass(frozen=True, kw_only=True)
class ContactParams(Settings):
    """Ground constants of Eqs. 5-8. Defaults carry the 52 kg robot's weight on one tip at 5 mm.

    Allowed: stiffnesses in (0, 1e9] N/m, dampings in (0, 1e6] N s/m, friction coefficients in
    (0, 10] with mu_k <= mu_s. Whether the integration step can carry them is checked where the
    step is known (`check_step`, called by `simulate`).
    """

    k_y: float = quantity(1.0e5, "N/m", "normal stiffness", gt=0, le=MAX_STIFFNESS)
    b_y: float = quantity(1.0e3, "N s/m", "normal damping", gt=0, le=MAX_DAMPING)
    k_x: float = quantity(1.0e5, "N/m", "tangential (static friction) stiffness", gt=0, le=MAX_STIFFNESS)
    b_x: float = quantity(1.0e3, "N s/m", "tangential damping", gt=0, le=MAX_DAMPING)
    mu_s: float = quantity(0.9, "-", "static friction coefficient", gt=0, le=MAX_FRICTION)
    mu_k: float = quantity(0.7, "-", "kinetic friction coefficient", gt=0, le=MAX_FRICTION)

    what = "contact constant"
    order = (("mu_k", "mu_s", "kinetic friction cannot exceed static friction"),)

    def as_array(self) -> np.ndarray:
        """The constants (6,) in `names()` order, as the compiled sample's ``cp`` input takes them."""
        return np.array([getattr(self, n) for n in self.names()])


@functools.lru_cache(maxsize=64)
def lightest_tip_mass(p: Params) -> float:
    """The lightest effective mass at a leg tip, kg: 1 / the largest eigenvalue of a tip's 2 x 2 block
    of J A^-1 J^T, in the reference posture `model.standing_state(p)` (knees bent 0.2 rad).

    About 0.33 kg for the default point-mass robot (0.41 kg in the walking start, 1.2 kg with rod
    inertias); it varies with the posture, down to a few hundredths of a kg near straight legs, so a
    step judged stable with it is a necessary condition, not a guarantee.
    """
    from bipedsym import model

    q, _ = model.standing_state(p)
    J = model.foot_jacobian(q, p)
    W = J @ np.linalg.solve(model.mass_matrix(q, p), J.T)
    return float(min(1.0 / np.linalg.eigvalsh(W[i : i + 2, i : i + 2]).max() for i in (0, 2)))


def check_step(cp: ContactParams, p: Params, integrator: str, step_dt: float, sample_dt: float | None = None) -> None:
    """Refuse ground springs the fixed step cannot integrate; warn of dampers it cannot.

    Each axis's spring-damper (k, b) on the lightest effective tip mass m_e (`lightest_tip_mass`) is
    a linear oscillator y'' = -(k/m_e) y - (b/m_e) y'. A spring the method cannot integrate at
    step_dt (RK4: dt sqrt(k/m_e) > 2.83; semi-implicit Euler: > 2) makes the contact force grow
    without bound: a ValueError naming the limit, the largest stable step and the softest ground
    that fixes it. A stable spring whose damping puts the step outside the stability region (about
    dt b/m_e > 2.79 for RK4) makes the force ring from step to step; the clipping F_n >= 0 and the
    friction cone keep it bounded (such runs can still walk, less accurately), so this warns
    (RuntimeWarning) with the same remedies. With `sample_dt`, the suggested step divides it.
    """
    verdict = _step_verdict(cp, p, integrator, step_dt, sample_dt)
    if verdict is not None:
        error, message = verdict
        if error:
            raise ValueError(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


@functools.lru_cache(maxsize=256)
def _step_verdict(cp: ContactParams, p: Params, integrator: str, step_dt: float,
                  sample_dt: float | None) -> tuple[bool, str] | None:
    """(is an error, message) of `check_step`, or None when the step is stable."""
    method = INTEGRATORS[integrator]
    m = lightest_tip_mass(p)
    for k_name, b_name in (("k_y", "b_y"), ("k_x", "b_x")):
        k, b = getattr(cp, k_name), getattr(cp, b_name)
        omega, c = math.sqrt(k / m), b / m
        if stable(method, step_dt * omega, step_dt * c):
            continue
        dt_max = largest_stable_step(method, omega, c)
        where = (f"ContactParams.{k_name} == {k:g} N/m, {b_name} == {b:g} N s/m on the lightest effective "
                 f"tip mass m_e ~ {m:.2g} kg at step_dt == {step_dt:g} s ({integrator})")
        step = f"step_dt <= {dt_max:.2g} s"
        if sample_dt is not None:
            n = math.ceil(sample_dt / dt_max)
            step = f"step_dt == {sample_dt / n:.3g} s (sample_dt / {n})"
        spring = spring_limit(method)
        if step_dt * omega > spring:
            return True, (f"ground too stiff for the integration step: {where}: dt sqrt({k_name}/m_e) == "
                          f"{step_dt * omega:.3g} exceeds the stability limit {spring:.3g}; use {step}, or softer "
                          f"ground ({k_name} <= {spring**2 * m / step_dt**2:.3g} N/m)")
        damper = damper_limit(method)
        return False, (f"ground damping beyond the stable step: {where}: dt {b_name}/m_e == {step_dt * c:.3g} (a "
                       f"pure damper's limit is {damper:.3g}) puts the step outside the stability region, and the "
                       f"contact force rings from step to step; use {step}, or less damping ({b_name} <= "
                       f"{damper * m / step_dt:.3g} N s/m)")
    return None


#: Bounds on a terrain: at most MAX_POINTS points (1e6 points are 16 MB, and 100 km of the
#: 0.1-0.3 m segments `rough` draws; a 60 s walk uses about 300), coordinates within
#: MAX_COORDINATE m of the origin (float64 still resolves a tip to 1e-10 m there), and a roughness
#: amplitude (height standard deviation) of at most MAX_AMPLITUDE m (for a leg of about 1 m, more
#: is a field of cliffs; the data set itself stays below 0.2 m).
MAX_POINTS, MAX_COORDINATE, MAX_AMPLITUDE = 1_000_000, 1.0e6, 1.0

_COORDINATE = Interval(ge=-MAX_COORDINATE, le=MAX_COORDINATE)


class Terrain:
    """A piecewise-linear ground surface y(x), from points with strictly increasing x (metres).

    At most MAX_POINTS points, every coordinate within MAX_COORDINATE m of the origin.
    """

    def __init__(self, points: np.ndarray, *, meta: dict | None = None):
        xy = real_array(points, "terrain points", 2)
        if xy.ndim != 2 or len(xy) < 2:
            raise ValueError(f"terrain points must have shape (n, 2) with n >= 2, got {xy.shape}")
        if len(xy) > MAX_POINTS:
            raise ValueError(f"terrain has {len(xy)} points, more than MAX_POINTS == {MAX_POINTS}")
        far = np.abs(xy).max()
        if far > MAX_COORDINATE:
            raise ValueError(f"terrain points must lie within {MAX_COORDINATE:g} m of the origin (x and y), "
                             f"got a coordinate of magnitude {far:g} m: shift the origin")
        steps = np.diff(xy[:, 0])
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise ValueError(
                f"terrain x must be strictly increasing; x[{i}] = {xy[i, 0]} is followed by x[{i + 1}] = {xy[i + 1, 0]}"
            )
        while len(xy) < WINDOW:  # subdivide: same surface, enough points for a full window
            mid = (xy[:-1] + xy[1:]) / 2
            xy = np.insert(xy, np.arange(1, len(xy)), mid, axis=0)
        self.points = np.ascontiguousarray(xy)
        self.points.setflags(write=False)
        self.meta = dict(meta or {})
        self._xs = self.points[:, 0].tolist()  # bisect on a list beats numpy for one scalar per sample

    @classmethod
    def flat(cls, height: float = 0.0, x_min: float = -100.0, x_max: float = 1000.0) -> Terrain:
        """Level ground at `height` m from `x_min` to `x_max` m."""
        for name, v in (("height", height), ("x_min", x_min), ("x_max", x_max)):
            _COORDINATE.check(name, v, "m")
        return cls(np.array([[x_min, height], [x_max, height]]), meta={"kind": "flat", "height": height})

    @classmethod
    def from_points(cls, xy) -> Terrain:
        """A polyline through the points `xy` (n, 2), m, x strictly increasing."""
        return cls(xy, meta={"kind": "points"})

    @classmethod
    def slope(cls, angle: float, x_min: float = -100.0, x_max: float = 100.0) -> Terrain:
        """A straight incline rising at `angle` rad (through the origin), |angle| < pi/2."""
        Interval(gt=-math.pi / 2, lt=math.pi / 2).check("angle", angle, "rad", "incline")
        for name, v in (("x_min", x_min), ("x_max", x_max)):
            _COORDINATE.check(name, v, "m")
        t = math.tan(angle)
        return cls(np.array([[x_min, x_min * t], [x_max, x_max * t]]), meta={"kind": "slope", "angle": angle})

    @classmethod
    def rough(
        cls,
        seed: int,
        *,
        length: float = 80.0,
        flat_until: float = 3.0,
        amplitude: float = 0.02,
        amplitude_at: float | None = None,
        segment: tuple[float, float] = (0.1, 0.3),
        x_start: float = -5.0,
    ) -> Terrain:
        """Seeded rough ground: flat up to `flat_until`, then ever rougher.

        Heights are independent normal deviates whose standard deviation grows linearly from 0 at
        `flat_until` to `amplitude` (m) at `amplitude_at` (default: `length`) and stays there;
        segment lengths are uniform in `segment` (m). The same seed gives the same points.

        Refused before anything is drawn: a seed that is not an integer >= 0; x_start < flat_until <
        length, amplitude_at > flat_until, all within MAX_COORDINATE m; 0 <= amplitude <=
        MAX_AMPLITUDE m; 0 < min <= max segment; and a terrain of more than MAX_POINTS points
        (a 1e-12 m segment; a length of 1e12 m is beyond MAX_COORDINATE already).
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed == {seed!r}, must be an integer >= 0")
        try:
            lo, hi = segment
        except (TypeError, ValueError):
            raise ValueError(f"segment == {segment!r}, must be a pair (min, max) of lengths, m") from None
        shortest, longest = (_COORDINATE.check(f"segment[{i}]", v, "m") for i, v in enumerate((lo, hi)))
        if not (0 < shortest <= longest):
            raise ValueError(f"segment == {segment}, must satisfy 0 < min <= max (m)")
        Interval(ge=0, le=MAX_AMPLITUDE).check("amplitude", amplitude, "m", "height standard deviation")
        start, flat, stop = (_COORDINATE.check(n, v, "m") for n, v in
                             (("x_start", x_start), ("flat_until", flat_until), ("length", length)))
        if stop <= flat:
            raise ValueError(f"length == {length} must exceed flat_until == {flat_until} (m)")
        if start >= flat:
            raise ValueError(f"x_start == {x_start} must be below flat_until == {flat_until} (m)")
        if amplitude_at is not None and _COORDINATE.check("amplitude_at", amplitude_at, "m") <= flat:
            raise ValueError(f"amplitude_at == {amplitude_at} must exceed flat_until == {flat_until} (m): the "
                             "roughness grows from 0 at flat_until to amplitude there")
        most = 2 + math.ceil((stop + 5.0 - flat) / shortest)  # every segment is at least that long
        if most > MAX_POINTS:
            raise ValueError(f"Terrain.rough(length == {length}, flat_until == {flat_until}, segment == {segment}) "
                             f"would make up to {most:.3g} points, more than MAX_POINTS == {MAX_POINTS}: shorten "
                             "length or lengthen the segments")
        end = length if amplitude_at is None else amplitude_at
        rng = np.random.default_rng(seed)
        xs = [x_start, flat_until]
        while xs[-1] < length + 5.0:
            xs.append(xs[-1] + rng.uniform(lo, hi))
        x = np.array(xs)
        sigma = amplitude * np.clip((x - flat_until) / (end - flat_until), 0.0, 1.0)
        y = sigma * rng.standard_normal(len(x))
        meta = {"kind": "rough", "seed": seed, "length": length, "flat_until": flat_until,
                "amplitude": amplitude, "amplitude_at": end, "segment": list(segment)}
        return cls(np.column_stack([x, y]), meta=meta)

    def height(self, x: ArrayLike) -> np.ndarray:
        """Surface height y(x), m, for an array of abscissae x of any shape, m (`line_height` on the segment under
        each; the end segments extend): the same bits as `height_at` at every x."""
        return surface_height(self.points, np.asarray(x, dtype=float))

    @property
    def xs(self) -> list[float]:
        """The points' abscissae x, m, in order, as a Python list (scalar lookups by `bisect` on a list
        beat NumPy's, once per sample); the terrain's own list: read it, do not change it."""
        return self._xs

    def window_start(self, x: float) -> int:
        """Index of the first of the WINDOW points handed to a sample for a tip at x."""
        i = bisect.bisect_right(self._xs, x) - 2
        return min(max(i, 0), len(self._xs) - WINDOW)

    def window_starts(self, x: ArrayLike) -> np.ndarray:
        """`window_start` of every abscissa of the array x (any shape, m), as integers of its shape."""
        xs = self.points[:, 0]
        return np.clip(np.searchsorted(xs, np.asarray(x, dtype=float), side="right") - 2, 0, len(xs) - WINDOW)

    def window(self, x: float) -> np.ndarray:
        """The WINDOW consecutive points around x, (WINDOW, 2), the segment under x second."""
        i = self.window_start(x)
        return self.points[i : i + WINDOW]

    def segment_index(self, x: float) -> int:
        """Index i of the segment points[i] -> points[i + 1] under x (the end segments extend): the
        last i with points[i, 0] <= x, clipped to the segments there are."""
        return min(max(bisect.bisect_right(self._xs, x) - 1, 0), len(self._xs) - 2)

    def segment_span(self, i: int) -> tuple[float, float]:
        """(lo, hi) m: the abscissae x in [lo, hi) whose segment (`segment_index`) is i; the end
        segments reach to -inf and inf."""
        xs = self._xs
        return xs[i] if i > 0 else -math.inf, xs[i + 1] if i < len(xs) - 2 else math.inf

    def segment_ends(self, i: int) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1), m, as floats: the points points[i] -> points[i + 1] that bound segment i
        (`segment_index`); `line_height` of them gives the height over the segment."""
        (x0, y0), (x1, y1) = self.points[i : i + 2].tolist()
        return x0, y0, x1, y1

    def height_at(self, x: float) -> float:
        """y(x) for one abscissa, m (`line_height` on the segment under x; scalar `height`)."""
        i = self.segment_index(x)
        (x0, y0), (x1, y1) = self.points[i], self.points[i + 1]
        return float(line_height(x, x0, y0, x1, y1))

    def __repr__(self) -> str:
        return f"Terrain({len(self.points)} points, x in [{self.points[0, 0]:g}, {self.points[-1, 0]:g}], {self.meta})"


# --- the contact law, written once for NumPy and CasADi --------------------------------------


def segment_frame(ops, window, x):
    """Origin, unit tangent and outward normal of the window segment under abscissa x.

    `window` is a flat sequence [x0, y0, x1, y1, ...] of WINDOW points; the first and last segments
    extend beyond the window. For an x over the span of a terrain's window (`Terrain.window`), the
    segment is the terrain's own (`Terrain.segment_index`), and the surface point above x lies at
    the height `line_height` gives (tests/test_ground.py).
    """
    def seg(i):
        ox, oy = window[2 * i], window[2 * i + 1]
        dx, dy = window[2 * i + 2] - ox, window[2 * i + 3] - oy
        n = ops.sqrt(dx * dx + dy * dy)
        return ox, oy, dx / n, dy / n

    ox, oy, tx, ty = seg(0)
    for i in range(1, WINDOW - 1):
        c = x >= window[2 * i]
        sx, sy, stx, sty = seg(i)
        ox, oy, tx, ty = ops.where(c, sx, ox), ops.where(c, sy, oy), ops.where(c, stx, tx), ops.where(c, sty, ty)
    return ox, oy, tx, ty, -ty, tx


def tip_force(ops, cp, window, pos, vel, touching, anchor):
    """Ground force on one tip, Eqs. 5-8.

    Arguments: `cp` ContactParams values (k_y, b_y, k_x, b_x, mu_s, mu_k); `window` the flat terrain
    window; `pos`, `vel` the tip (x, y) and its velocity; `touching` 1.0 when the tip was in contact at
    the start of the step, with `anchor` the stored touch-down point (x, y) on the surface.

    Returns (F_x, F_y, penetration, sliding, foot_x, foot_y): the world-frame force, the penetration
    depth -y' (positive inside the ground), 1.0 if the static limit is exceeded, and the tip's foot
    point on the surface (where a new or sliding anchor goes).
    """
    k_y, b_y, k_x, b_x, mu_s, mu_k = cp
    ox, oy, tx, ty, nx, ny = segment_frame(ops, window, pos[0])
    rx, ry = pos[0] - ox, pos[1] - oy
    y_ = rx * nx + ry * ny
    yd_ = vel[0] * nx + vel[1] * ny
    xd_ = vel[0] * tx + vel[1] * ty
    inside = y_ < 0
    F_n = ops.where(inside, ops.maximum(0.0, -k_y * y_ - b_y * yd_), 0.0)
    foot_x, foot_y = pos[0] - y_ * nx, pos[1] - y_ * ny
    # Stretch of the static-friction spring: tip minus anchor along the current tangent; a tip
    # that was not touching yet is anchored where it is.
    stretch = ops.where(touching > 0.5, (pos[0] - anchor[0]) * tx + (pos[1] - anchor[1]) * ty, 0.0)
    F_stick = -k_x * stretch - b_x * xd_
    sliding = ops.abs(F_stick) > mu_s * F_n
    F_t = ops.where(inside, ops.where(sliding, mu_k * F_n * ops.sign(F_stick), F_stick), 0.0)
    F_x = F_t * tx + F_n * nx
    F_y = F_t * ty + F_n * ny
    return F_x, F_y, -y_, ops.where(ops.and_(inside, sliding), 1.0, 0.0), foot_x, foot_y


def next_contact_state(ops, cp, window, pos, vel, touching, anchor):
    """Contact state after a step: touching iff penetrating; the anchor set on touch-down, moved
    with the tip while sliding, kept while sticking."""
    _, _, pen, sliding, foot_x, foot_y = tip_force(ops, cp, window, pos, vel, touching, anchor)
    inside = pen > 0
    move = ops.or_(touching < 0.5, sliding > 0.5)
    new_touching = ops.where(inside, 1.0, 0.0)
    ax = ops.where(inside, ops.where(move, foot_x, anchor[0]), 0.0)
    ay = ops.where(inside, ops.where(move, foot_y, anchor[1]), 0.0)
    return new_touching, ax, ay, sliding, pen
