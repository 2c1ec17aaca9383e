"""The walking controller's per-sample logic in C: `WalkingController.__call__` written out, for
`simulate`'s compiled loop (`bipedsym.sim.compiled.SampleLoop`), which runs the controller, the
sample function, the stop checks and the recording for many samples per call from Python.

`bipedsym.control.walking.WalkingController` stays the readable reference; this is the same
algorithm, operation for operation, in the same order, so that it gives the same bits:

* every expression keeps Python's evaluation order (left to right, the same parentheses), and the
  library is compiled with -ffp-contract=off (no fused multiply-adds) and without -ffast-math;
* `min` and `max` are Python's (`py_min(a, b)` is b if b < a, else a: the same choice on ties of
  signed zeros);
* sin, cos, atan2 and acos are the C library's, which is what Python's math module calls (its
  builtins switched off, so the compiler neither folds nor fuses sin and cos into sincos);
* `math.hypot` is CPython's own algorithm, not the C library's hypot (which differs in the last
  bit for some inputs): its `vector_norm` ported here, the version of the running interpreter
  (3.11's Veltkamp-Dekker squaring, or 3.12's fma form), checked against math.hypot by
  tests/test_compiled_controller.py;
* the terrain lookups are the same searches (bisect_right, bisect_left) on the same points.

The controller's finite-state machine (stance, step timers, the step's lift-off and frozen landing
points, the filtered speed, the last samples and targets) lives in a C struct, `walk_t`, copied from
the Python controller before a run (`CompiledWalking.load`) and back after it (`store`), so a run
may be continued by either path and the controller's attributes (`steps`, `stance`, ...) read the
same after either.
"""

from __future__ import annotations

import ctypes
import sys
from functools import cache
from pathlib import Path

import numpy as np

from bipedsym.cbuild import arch_flags, build_mode, load_library
from bipedsym.model.kinematics import MAX_REACH, MIN_REACH_MARGIN
from bipedsym.sim.vector_field import COMMAND, N_COMMAND, N_JOINTS, N_Q

# The struct's fields, in the C declaration's order; the gains are WalkGains' fields by name.
_BODY = ("r0", "l1", "l2", "r1", "r2", "w0", "w1", "w2", "min_reach_margin", "max_reach", "knee_drift_s",
         "sample_dt")
_INTS = ("stance", "steps", "n_prev", "has_step", "frozen_set", "has_vf", "has_last", "segment", "n_points")
_STATE = ("t_switch", "step_x", "step_y", "frozen", "step_knee", "vf", "last_phi", "last_gamma")

# CPython's math.hypot for two finite numbers (Modules/mathmodule.c: math_hypot -> vector_norm).
_HYPOT_311 = r"""
/* CPython 3.10/3.11 vector_norm for n = 2: lossless scaling, Veltkamp-Dekker squaring, compensated
   sums, one correction of the square root. */
static double py_hypot(double a, double b) {
  const double T27 = 134217729.0; /* ldexp(1.0, 27) + 1.0 */
  double vec[2], max = 0.0, x, scale, oldcsum, csum = 1.0, frac1 = 0.0, frac2 = 0.0, frac3 = 0.0;
  double t, hi, lo, h;
  int max_e, found_nan = 0;
  vec[0] = fabs(a);
  vec[1] = fabs(b);
  for (int i = 0; i < 2; ++i) {
    found_nan |= isnan(vec[i]);
    if (vec[i] > max) max = vec[i];
  }
  if (isinf(max)) return max;
  if (found_nan) return NAN;
  if (max == 0.0) return max;
  frexp(max, &max_e);
  if (max_e >= -1023) {
    scale = ldexp(1.0, -max_e);
    for (int i = 0; i < 2; ++i) {
      x = vec[i];
      x *= scale;
      t = x * T27;
      hi = t - (t - x);
      lo = x - hi;
      x = hi * hi;
      oldcsum = csum;
      csum += x;
      frac1 += (oldcsum - csum) + x;
      x = 2.0 * hi * lo;
      oldcsum = csum;
      csum += x;
      frac2 += (oldcsum - csum) + x;
      frac3 += lo * lo;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
    x = h;
    t = x * T27;
    hi = t - (t - x);
    lo = x - hi;
    x = -hi * hi;
    oldcsum = csum;
    csum += x;
    frac1 += (oldcsum - csum) + x;
    x = -2.0 * hi * lo;
    oldcsum = csum;
    csum += x;
    frac2 += (oldcsum - csum) + x;
    x = -lo * lo;
    oldcsum = csum;
    csum += x;
    frac3 += (oldcsum - csum) + x;
    x = csum - 1.0 + (frac1 + frac2 + frac3);
    return (h + x / (2.0 * h)) / scale;
  }
  for (int i = 0; i < 2; ++i) {
    x = vec[i];
    x /= max;
    x = x * x;
    oldcsum = csum;
    csum += x;
    frac1 += (oldcsum - csum) + x;
  }
  return max * sqrt(csum - 1.0 + frac1);
}
"""

_HYPOT_312 = r"""
/* CPython 3.12+ vector_norm for n = 2: lossless scaling, fma squaring, compensated sums, one
   correction of the square root. */
static double py_hypot(double a, double b) {
  double vec[2], max = 0.0, x, h, scale, csum = 1.0, frac1 = 0.0, frac2 = 0.0, hi, lo, shi, slo;
  int max_e, found_nan = 0;
  vec[0] = fabs(a);
  vec[1] = fabs(b);
  for (int i = 0; i < 2; ++i) {
    found_nan |= isnan(vec[i]);
    if (vec[i] > max) max = vec[i];
  }
  if (isinf(max)) return max;
  if (found_nan) return NAN;
  if (max == 0.0) return max;
  frexp(max, &max_e);
  if (max_e < -1023) {
    const double dbl_min = 2.2250738585072014e-308;
    return dbl_min * py_hypot(vec[0] / dbl_min, vec[1] / dbl_min);
  }
  scale = ldexp(1.0, -max_e);
  for (int i = 0; i < 2; ++i) {
    x = vec[i];
    x *= scale;
    hi = x * x;
    lo = fma(x, x, -hi);
    shi = csum + hi;
    slo = (csum - shi) + hi;
    csum = shi;
    frac1 += lo;
    frac2 += slo;
  }
  h = sqrt(csum - 1.0 + (frac1 + frac2));
  hi = -h * h;
  lo = fma(-h, h, -hi);
  shi = csum + hi;
  slo = (csum - shi) + hi;
  csum = shi;
  frac1 += lo;
  frac2 += slo;
  x = csum - 1.0 + (frac1 + frac2);
  h += x / (2.0 * h);
  return h / scale;
}
"""

_WALK_C = r"""
/* Generated by bipedsym.control.compiled_walking (the template _WALK_C there) -- DO NOT EDIT.
   WalkingController.__call__ (bipedsym/control/walking.py) operation for operation. */
#include <math.h>
#include <string.h>

/* Python's min(a, b), max(a, b) of floats: a unless b compares below (above) it. */
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }
%(hypot)s
typedef struct {
  %(gains)s
} walk_gains_t;

typedef struct {
  walk_gains_t g;
  %(body)s
  const double* terrain; /* (n_points, 2) */
  %(ints)s
  %(state)s
  double prev[%(n_q)d], prev2[%(n_q)d];
} walk_t;

/* bisect.bisect_right / bisect_left over the terrain's x. */
static long long bisect_right(const double* pts, long long n, double x) {
  long long lo = 0, hi = n;
  while (lo < hi) {
    long long mid = (lo + hi) / 2;
    if (x < pts[2 * mid]) hi = mid; else lo = mid + 1;
  }
  return lo;
}

static long long bisect_left(const double* pts, long long n, double x) {
  long long lo = 0, hi = n;
  while (lo < hi) {
    long long mid = (lo + hi) / 2;
    if (pts[2 * mid] < x) lo = mid + 1; else hi = mid;
  }
  return lo;
}

/* WalkingController._height: the terrain's height at x (Terrain.segment_index, line_height). */
static double height(walk_t* c, double x) {
  const double* p = c->terrain;
  long long i = c->segment;
  if (!(p[2 * i] <= x && x < p[2 * i + 2])) {
    i = bisect_right(p, c->n_points, x) - 1;
    i = i < 0 ? 0 : i;
    i = i > c->n_points - 2 ? c->n_points - 2 : i;
    c->segment = i;
  }
  const double x0 = p[2 * i], y0 = p[2 * i + 1];
  return y0 + (p[2 * i + 3] - y0) * (x - x0) / (p[2 * i + 2] - x0);
}

/* WalkingController._max_height: the highest terrain point over [a, b]. */
static double max_height(walk_t* c, double a, double b) {
  double h = py_max(height(c, a), height(c, b));
  long long i = bisect_right(c->terrain, c->n_points, a);
  long long j = bisect_left(c->terrain, c->n_points, b);
  long long end = j < c->n_points ? j : c->n_points;
  for (long long k = i; k < end; ++k)
    if (c->terrain[2 * k + 1] > h) h = c->terrain[2 * k + 1];
  return h;
}

/* SampleKinematics.__call__: tips [xL, yL, xR, yR], hip (x, y), com x and its rate. */
static void kinematics(const walk_t* c, const double* q, const double* qd, double* tips, double* hip, double* com,
                       double* comd) {
  const double r0 = c->r0, l1 = c->l1, l2 = c->l2, r1 = c->r1, r2 = c->r2;
  const double w0 = c->w0, w1 = c->w1, w2 = c->w2;
  const double x0 = q[0], y0 = q[1], a = q[2], xd0 = qd[0], ad = qd[2];
  const double sa = sin(a), ca = cos(a);
  const double hx = x0 - r0 * sa, hy = y0 - r0 * ca;
  const double hxd = xd0 - r0 * ca * ad;
  double m = w0 * x0, md = w0 * xd0;
  for (int j = 0; j < 2; ++j) {
    const double th = a - q[3 + j];
    const double ts = th + q[5 + j];
    const double thd = ad - qd[3 + j];
    const double tsd = thd + qd[5 + j];
    const double st = sin(th), ct = cos(th), ss = sin(ts), cs = cos(ts);
    const double kx = hx - l1 * st, ky = hy - l1 * ct;
    const double kxd = hxd - l1 * ct * thd;
    tips[2 * j] = kx - l2 * ss;
    tips[2 * j + 1] = ky - l2 * cs;
    m += w1 * (hx - r1 * st) + w2 * (kx - r2 * ss);
    md += w1 * (hxd - r1 * ct * thd) + w2 * (kxd - r2 * cs * tsd);
  }
  hip[0] = hx;
  hip[1] = hy;
  *com = m;
  *comd = md;
}

/* bipedsym.model.kinematics.leg_ik. */
static void leg_ik(const walk_t* c, double dx, double dy, double* phi, double* gamma) {
  const double l1 = c->l1, l2 = c->l2;
  const double reach = py_min(py_max(py_hypot(dx, dy), fabs(l1 - l2) + c->min_reach_margin), c->max_reach * (l1 + l2));
  const double cc = (reach * reach - l1 * l1 - l2 * l2) / (2 * l1 * l2);
  *gamma = acos(py_min(py_max(cc, -1.0), 1.0));
  *phi = atan2(dx, -dy) + atan2(l2 * sin(*gamma), l1 + l2 * cos(*gamma));
}

/* WalkingController.swing_path: the planned tip point (x_d, y_d). */
static void swing_path(walk_t* c, double phase, const double* hip, const double* tips, double com, double v,
                       double* x_out, double* y_out) {
  const walk_gains_t* g = &c->g;
  const long long s = c->stance, w = 1 - c->stance;
  const double x_tip = tips[2 * w];
  double u = py_min(phase / g->swing_time, 1.0);
  const double x_lo = c->step_x, y_lo = c->step_y;
  double x_land;
  if (c->frozen_set) {
    x_land = c->frozen;
  } else {
    const double k = py_min(py_max(g->k0 + g->k_s * (v - g->speed), 0.0), 0.9);
    x_land = py_min(com + g->t_c * v * k, hip[0] + 0.45);
    if (x_land < tips[2 * s] + g->min_step) {
      u = py_min(u, g->descend_fraction);
      x_land = tips[2 * s] + g->min_step;
    } else if (u >= g->descend_fraction) {
      c->frozen_set = 1;
      c->frozen = x_land;
    }
  }
  const double su = u * u * (3 - 2 * u);
  const double x_d = x_lo + (x_land - x_lo) * su;
  const double y_land = height(c, x_land);
  const double a = py_min(x_tip, x_d), b = x_land - g->landing_zone;
  const double obstacle = b > a ? max_height(c, a, b) : -INFINITY;
  const double top = py_max(py_max(obstacle, y_land), y_lo) + g->clearance;
  const double r = py_min(u / g->rise_fraction, 1.0);
  double y_d = y_lo + (top - y_lo) * r * r * (3 - 2 * r);
  if (u > g->descend_fraction) {
    const double f = (u - g->descend_fraction) / (1 - g->descend_fraction);
    y_d += (y_land - g->press - y_d) * f * f * (3 - 2 * f);
  }
  if (obstacle > -INFINITY) y_d = py_max(y_d, obstacle + g->min_clearance);
  *x_out = x_d;
  *y_out = y_d;
}

/* WalkingController.__call__(t, q, qd): the command (20,) [target, kp, kd, feedforward, limit].
   Returns 0, or 1 if a target or feedforward is not finite (JointCommand would refuse it). */
int walk_control(void* state, double t, const double* q, const double* qd, double* cmd) {
  walk_t* c = (walk_t*)state;
  const walk_gains_t* g = &c->g;
  double rate[%(n_q)d];
  if (c->n_prev == 0) {
    for (int i = 0; i < %(n_q)d; ++i) rate[i] = qd[i];
  } else {
    const double* prev = c->n_prev == 2 ? c->prev2 : c->prev;
    const double inv = 1.0 / (c->sample_dt * (c->n_prev == 2 ? 2 : 1));
    for (int i = 0; i < %(n_q)d; ++i) rate[i] = (q[i] - prev[i]) * inv;
  }
  if (c->n_prev > 0) memcpy(c->prev2, c->prev, sizeof c->prev);
  memcpy(c->prev, q, sizeof c->prev);
  c->n_prev = c->n_prev > 0 ? 2 : 1;
  double tips[4], hip[2], com, v;
  kinematics(c, q, qd, tips, hip, &com, &v);
  double vf = c->has_vf ? c->vf + (v - c->vf) * py_min(c->sample_dt / g->tau_v, 1.0) : v;
  c->vf = vf;
  c->has_vf = 1;
  double phase = t - c->t_switch;
  long long s = c->stance, w = 1 - s;
  /* stance switch */
  const double swing_x = tips[2 * w];
  const double gap = tips[2 * w + 1] - height(c, swing_x);
  const int landed = phase > g->t_min && swing_x > tips[2 * s] && gap <= 0.0;
  const int late = phase > g->t_max && (gap <= g->air_tol || phase > g->t_max + g->t_air);
  if (landed || late) {
    const long long tmp = s;
    s = w;
    w = tmp;
    c->stance = s;
    c->t_switch = t;
    phase = 0.0;
    c->steps += 1;
  }
  if (landed || late || !c->has_step) {
    c->has_step = 1;
    c->step_x = tips[2 * w];
    c->step_y = tips[2 * w + 1];
    c->frozen_set = 0;
    c->frozen = 0.0;
    c->step_knee = q[5 + s];
    c->has_last = 0;
  }
  const double alpha = q[2], alpha_rate = rate[2];
  const long long hs = 3 + s, hw = 3 + w, ks = 5 + s, kw = 5 + w;
  const double lim = g->limit;
  double* target = cmd + %(target)d;
  double* kp = cmd + %(kp)d;
  double* kd = cmd + %(kd)d;
  double* ff = cmd + %(ff)d;
  /* swing leg */
  double x_d, y_d, phi, gamma, phi_rate = 0.0, gamma_rate = 0.0;
  swing_path(c, phase, hip, tips, com, vf, &x_d, &y_d);
  leg_ik(c, x_d - hip[0], y_d - hip[1], &phi, &gamma);
  if (c->has_last) {
    phi_rate = (phi - c->last_phi) / c->sample_dt;
    gamma_rate = (gamma - c->last_gamma) / c->sample_dt;
  }
  c->has_last = 1;
  c->last_phi = phi;
  c->last_gamma = gamma;
  target[w] = phi + alpha;
  kp[w] = g->kp_swing_hip;
  kd[w] = g->kd_hip;
  ff[w] = -g->kd_swing_hip_slow * (rate[hw] - alpha_rate - g->rate_feedforward * phi_rate);
  const double m_swing = g->kp_swing_hip * (target[w] - q[hw]) - g->kd_hip * qd[hw] + ff[w];
  target[2 + w] = gamma;
  kp[2 + w] = g->kp_swing_knee;
  kd[2 + w] = g->kd_knee;
  ff[2 + w] = -g->kd_swing_knee_slow * (rate[kw] - g->rate_feedforward * gamma_rate);
  /* stance hip: the torso */
  const double alpha_t = g->alpha_d + g->c_a * (g->speed - v);
  target[s] = q[hs] - alpha + alpha_t;
  kp[s] = g->kp_torso;
  kd[s] = g->kd_torso;
  ff[s] = -g->kd_torso_slow * alpha_rate - py_min(py_max(m_swing, -lim), lim);
  /* stance knee */
  const double ramp = py_max(0.0, 1.0 - phase / c->knee_drift_s);
  target[2 + s] = g->stance_knee + (c->step_knee - g->stance_knee) * ramp;
  kp[2 + s] = g->kp_knee;
  kd[2 + s] = g->kd_knee;
  ff[2 + s] = -g->kd_knee_slow * rate[ks];
  for (int j = 0; j < %(n_joints)d; ++j) cmd[%(limit)d + j] = lim < %(big)r ? lim : %(big)r;
  for (int j = 0; j < %(n_joints)d; ++j)
    if (!isfinite(target[j]) || !isfinite(ff[j])) return 1;
  return 0;
}

/* For the tests: CPython's math.hypot as compiled here. */
double walk_py_hypot(double a, double b) { return py_hypot(a, b); }
"""


def _gain_names() -> tuple[str, ...]:
    from bipedsym.control.walking import WalkGains

    return WalkGains.names()


def source() -> str:
    """The C source: the template filled with `WalkGains`' fields, the layouts and the running
    interpreter's hypot."""
    from bipedsym.sim.run import _BIG

    def decl(ctype, names):
        return f"{ctype} {', '.join(names)};"

    return _WALK_C % {
        "hypot": _HYPOT_311 if sys.version_info < (3, 12) else _HYPOT_312,
        "gains": decl("double", _gain_names()), "body": decl("double", _BODY), "ints": decl("long long", _INTS),
        "state": decl("double", _STATE), "n_q": N_Q, "n_joints": N_JOINTS, "target": COMMAND["target"].start,
        "kp": COMMAND["kp"].start, "kd": COMMAND["kd"].start, "ff": COMMAND["feedforward"].start,
        "limit": COMMAND["limit"].start, "big": _BIG,
    }


# -fno-builtin: sin, cos, atan2, acos, sqrt, fma, frexp, ldexp are the C library's calls, as in
# Python (never folded, fused into sincos or expanded inline); -ffp-contract=off: no fused multiply-adds.
_FLAGS = ("-O2", "-ffp-contract=off", "-fno-builtin")


@cache
def _library(mode: str) -> ctypes.CDLL:
    """The compiled controller of build `mode` (`bipedsym.cbuild.build_mode`), built on first use."""
    text = source()

    def write_sources(tmp: Path) -> list[Path]:
        path = tmp / "walking.c"
        path.write_text(text)
        return [path]

    lib = load_library("walking_control", [text, Path(__file__).read_bytes()], write_sources,
                       (*_FLAGS, *arch_flags()), hint=", or WalkingController(..., compiled=False)")
    ptr = ctypes.POINTER(ctypes.c_double)
    lib.walk_control.argtypes = [ctypes.c_void_p, ctypes.c_double, ptr, ptr, ptr]
    lib.walk_control.restype = ctypes.c_int
    lib.walk_py_hypot.argtypes = [ctypes.c_double, ctypes.c_double]
    lib.walk_py_hypot.restype = ctypes.c_double
    return lib


def library() -> ctypes.CDLL:
    """The compiled controller (cached per build)."""
    return _library(build_mode())


@cache
def _struct_type() -> type[ctypes.Structure]:
    gains = type("_WalkGains", (ctypes.Structure,), {"_fields_": [(n, ctypes.c_double) for n in _gain_names()]})
    fields = [("g", gains), *((n, ctypes.c_double) for n in _BODY), ("terrain", ctypes.c_void_p),
              *((n, ctypes.c_longlong) for n in _INTS), *((n, ctypes.c_double) for n in _STATE),
              ("prev", ctypes.c_double * N_Q), ("prev2", ctypes.c_double * N_Q)]
    return type("_Walk", (ctypes.Structure,), {"_fields_": fields})


class CompiledWalking:
    """A `WalkingController` as the compiled function `walk_control` and its state, a `walk_t`.

    `function` and `state` are the addresses `bipedsym.sim.compiled.SampleLoop` calls
    ``walk_control(state, t, q, qd, command)`` with; `load` copies a controller's gains, body,
    terrain and finite-state machine into the struct, `store` the machine back. Calling the object,
    ``(t, q, qd) -> command (20,)``, runs one sample (the tests compare it with the Python controller).
    """

    def __init__(self, controller):
        lib = library()
        self._fn = lib.walk_control
        self.function = ctypes.cast(lib.walk_control, ctypes.c_void_p).value
        self._s = _struct_type()()
        self.state = ctypes.addressof(self._s)
        self._command = np.zeros(N_COMMAND)
        self.load(controller)

    def load(self, controller) -> None:
        """Copy the controller's gains, body, terrain and state into the struct."""
        from bipedsym.control.walking import KNEE_DRIFT_S

        s = self._s
        for name in _gain_names():
            setattr(s.g, name, float(getattr(controller.gains, name)))
        kin = controller._kinematics.__self__  # the SampleKinematics the Python path calls
        s.r0, s.l1, s.l2, s.r1, s.r2 = kin.r0, kin.l1, kin.l2, kin.r1, kin.r2
        s.w0, s.w1, s.w2 = kin.weights
        s.min_reach_margin, s.max_reach, s.knee_drift_s = MIN_REACH_MARGIN, MAX_REACH, KNEE_DRIFT_S
        s.sample_dt = controller.sample_dt
        self._terrain = np.ascontiguousarray(controller.terrain.points, dtype=float)  # kept alive with the struct
        s.terrain, s.n_points = self._terrain.ctypes.data, len(self._terrain)
        s.stance, s.steps, s.t_switch, s.segment = controller.stance, controller.steps, controller.t_switch, \
            controller._segment
        prev, prev2 = controller._prev, controller._prev2
        s.n_prev = 0 if prev is None else 1 if prev2 is None else 2
        s.prev[:] = prev or [0.0] * N_Q
        s.prev2[:] = prev2 or [0.0] * N_Q
        step = controller._step
        s.has_step = step is not None
        s.step_x, s.step_y, frozen, s.step_knee = step or (0.0, 0.0, None, 0.0)
        s.frozen_set, s.frozen = frozen is not None, 0.0 if frozen is None else frozen
        vf = controller._v_filtered
        s.has_vf, s.vf = vf is not None, 0.0 if vf is None else vf
        last = controller._last_targets
        s.has_last = last is not None
        s.last_phi, s.last_gamma = last or (0.0, 0.0)

    def store(self, controller) -> None:
        """Copy the struct's finite-state machine back into the controller's attributes."""
        s = self._s
        controller.stance, controller.steps, controller.t_switch = int(s.stance), int(s.steps), s.t_switch
        controller._segment = int(s.segment)
        controller._prev = None if s.n_prev == 0 else list(s.prev)
        controller._prev2 = None if s.n_prev < 2 else list(s.prev2)
        controller._step = [s.step_x, s.step_y, s.frozen if s.frozen_set else None, s.step_knee] if s.has_step \
            else None
        controller._v_filtered = s.vf if s.has_vf else None
        controller._last_targets = (s.last_phi, s.last_gamma) if s.has_last else None

    def __call__(self, t: float, q, qd) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=float)
        qd = np.ascontiguousarray(qd, dtype=float)
        ptr = ctypes.POINTER(ctypes.c_double)
        if self._fn(self.state, t, q.ctypes.data_as(ptr), qd.ctypes.data_as(ptr), self._command.ctypes.data_as(ptr)):
            raise ValueError(f"the compiled walking controller's command is not finite at t = {t:.4f} s: "
                             f"{self._command.tolist()}")
        return self._command.copy()


def py_hypot(a: float, b: float) -> float:
    """CPython's math.hypot(a, b) as the compiled controller computes it (for the tests)."""
    return library().walk_py_hypot(a, b)
