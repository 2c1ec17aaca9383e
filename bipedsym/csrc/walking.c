/* The walking controller of bipedsym (bipedsym.control.walking, whose module docstring describes the
   algorithm): its one implementation. WalkingController.__call__ calls `walk_control` once per
   sample; simulate's compiled loop (sample_loop.c) calls it between samples with no Python between.

   Its state, a walk_t (walk_state.h, generated from the Python binding's field lists, so the two
   cannot drift), holds the gains, the body's constants, the terrain and the finite-state machine.
   Compiled with -ffp-contract=off and -fno-builtin: every rounding as written, sin, cos, atan2 and
   acos the C library's (never folded or fused into sincos), so the commands are reproducible to the
   bit for a given C library. */
#include <math.h>
#include <string.h>

#include "layout.h"
#include "pymath.h"
#include "terrain.h"
#include "walk_model.h"
#include "walk_state.h"
#include "walking.h"

/* A side's coordinate of q, and its joint in the command's order, is its left one's + the side (0
   left, 1 right): the stance's hip is q[Q_BETA_L + stance], its target target[JOINT_BETA_L + stance]. */
_Static_assert(Q_BETA_R == Q_BETA_L + 1 && Q_GAMMA_R == Q_GAMMA_L + 1, "q's right joints follow their left ones");
_Static_assert(JOINT_BETA_R == JOINT_BETA_L + 1 && JOINT_GAMMA_R == JOINT_GAMMA_L + 1,
               "the command's right joints follow their left ones");

/* The terrain's height at x, the segment under the last lookup tried first (the tips stay on a
   segment for many samples). */
static double height(walk_t* c, double x) {
  const double* p = c->terrain;
  long long i = c->segment;
  if (!(p[2 * i] <= x && x < p[2 * i + 2])) i = c->segment = terrain_segment(p, c->n_points, x);
  return terrain_line_height(p, i, x);
}

/* The highest terrain point over [a, b]: the polyline's maximum, its ends or the vertices inside. */
static double max_height(walk_t* c, double a, double b) {
  double h = py_max(height(c, a), height(c, b));
  const long long i = terrain_bisect_right(c->terrain, c->n_points, a);
  const long long j = terrain_bisect_left(c->terrain, c->n_points, b);
  const long long end = j < c->n_points ? j : c->n_points;
  for (long long k = i; k < end; ++k)
    if (c->terrain[2 * k + 1] > h) h = c->terrain[2 * k + 1];
  return h;
}

/* One call of a generated function (walk_model.h: CasADi's C of the derivation's functions, written
   at every build by bipedsym.control.compiled_walking), on work arrays of the sizes it needs. */
typedef int (*model_fn)(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);

static void call_model(model_fn f, const double* const* arg, double* out) {
  const casadi_real* a[WALK_MODEL_SZ_ARG];
  casadi_real* r[WALK_MODEL_SZ_RES] = {out};
  casadi_int iw[WALK_MODEL_SZ_IW];
  casadi_real w[WALK_MODEL_SZ_W];
  for (int i = 0; i < WALK_MODEL_SZ_ARG; ++i) a[i] = arg[i];
  f(a, r, iw, w, 0);
}

/* out (WALK_KIN_N,): at WALK_KIN_TIPS the tips [xL, yL, xR, yR] and at WALK_KIN_HIP the hip (x, y),
   m, at WALK_KIN_COM the centre of mass's x, m, at WALK_KIN_COMD its rate, m/s (walk_model_kinematics:
   the derivation's foot_positions, joint_positions, center_of_mass and center_of_mass_velocity). */
static void kinematics(const walk_t* c, const double* q, const double* qd, double* out) {
  const double* arg[WALK_MODEL_SZ_ARG] = {q, qd, c->p};
  call_model(walk_model_kinematics, arg, out);
}

/* Two-link inverse kinematics (the derivation's leg_ik, as bipedsym.model.kinematics.leg_ik): the
   thigh's forward angle from the downward vertical and the knee flexion, rad, that put the tip at
   (dx, dy) from the hip, the reach clipped to [|l1 - l2| + min_reach_margin, max_reach (l1 + l2)].
   CasADi's C clips with fmin and fmax, which pass over a NaN (NumPy's minimum propagates it): the
   controller calls it on finite states only (the loop stops a run at a non-finite one). */
static void leg_ik(const walk_t* c, double dx, double dy, double* phi, double* gamma) {
  const double d[2] = {dx, dy}, reach[2] = {c->min_reach_margin, c->max_reach};
  const double* arg[WALK_MODEL_SZ_ARG] = {d, c->p, reach};
  double out[2];
  call_model(walk_model_leg_ik, arg, out);
  *phi = out[0];
  *gamma = out[1];
}

/* The stance knee's goal for a step whose stance tip touched down at (x, y), m: stance_knee, moved by
   height_share towards the flexion that puts the hip hip_height above the ground around the tip (the
   mean height at x - ground_window, x, x + ground_window) with the leg vertical. A tip on a bump
   bends the knee, one in a dip straightens it, so the hip follows the ground's mean, not each
   foothold (a straight leg vaulting over every bump stalls the body on rough ground). */
static double knee_goal(walk_t* c, double x, double y) {
  const walk_gains_t* g = &c->g;
  if (g->height_share == 0.0) return g->stance_knee;
  const double w = g->ground_window;
  const double ground = (height(c, x - w) + height(c, x) + height(c, x + w)) / 3.0;
  double phi, knee;
  leg_ik(c, 0.0, y - g->hip_height - ground, &phi, &knee);  /* the tip hip_height + ground - y below the hip */
  return g->stance_knee + g->height_share * (knee - g->stance_knee);
}

/* The swing tip's planned point (x_d, y_d), m, at `phase` s into the step; freezes the landing
   point once the descent begins (so once per sample). */
static void swing_path(walk_t* c, double phase, const double* hip, const double* tips, double com, double v,
                       double* x_out, double* y_out, double* x_land_out) {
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
  *x_land_out = x_land;
}

/* The walking controller, one sample: the command (N_COMMAND,) [target, kp, kd, feedforward, limit]
   for the state q (N_Q,), qd (N_Q,) at time t, s (control_fn of sample_loop.h). Returns 0, or 1 if a
   target or feedforward is not finite (JointCommand would refuse it). */
int walk_control(void* state, double t, const double* q, const double* qd, double* cmd) {
  walk_t* c = (walk_t*)state;
  const walk_gains_t* g = &c->g;
  double rate[N_Q];
  if (c->n_prev == 0) {
    for (int i = 0; i < N_Q; ++i) rate[i] = qd[i];
  } else {
    const double* prev = c->n_prev == 2 ? c->prev2 : c->prev;
    const double inv = 1.0 / (c->sample_dt * (c->n_prev == 2 ? 2 : 1));
    for (int i = 0; i < N_Q; ++i) rate[i] = (q[i] - prev[i]) * inv;
  }
  if (c->n_prev > 0) memcpy(c->prev2, c->prev, sizeof c->prev);
  memcpy(c->prev, q, sizeof c->prev);
  c->n_prev = c->n_prev > 0 ? 2 : 1;
  double kin[WALK_KIN_N];
  kinematics(c, q, qd, kin);
  const double *tips = kin + WALK_KIN_TIPS, *hip = kin + WALK_KIN_HIP;
  const double com = kin[WALK_KIN_COM], v = kin[WALK_KIN_COMD];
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
    c->step_knee = q[Q_GAMMA_L + s];
    c->knee_goal = knee_goal(c, tips[2 * s], tips[2 * s + 1]);
    c->has_last = 0;
  }
  const double alpha = q[Q_ALPHA], alpha_rate = rate[Q_ALPHA];
  const long long hs = Q_BETA_L + s, hw = Q_BETA_L + w, ks = Q_GAMMA_L + s, kw = Q_GAMMA_L + w;
  const double lim = g->limit;
  double* target = cmd + COMMAND_TARGET;
  double* kp = cmd + COMMAND_KP;
  double* kd = cmd + COMMAND_KD;
  double* ff = cmd + COMMAND_FEEDFORWARD;
  /* swing leg */
  double x_d, y_d, x_land, phi, gamma, phi_rate = 0.0, gamma_rate = 0.0;
  swing_path(c, phase, hip, tips, com, vf, &x_d, &y_d, &x_land);
  leg_ik(c, x_d - hip[0], y_d - hip[1], &phi, &gamma);
  if (c->has_last) {
    phi_rate = (phi - c->last_phi) / c->sample_dt;
    gamma_rate = (gamma - c->last_gamma) / c->sample_dt;
  }
  c->has_last = 1;
  c->last_phi = phi;
  c->last_gamma = gamma;
  const long long jhs = JOINT_BETA_L + s, jhw = JOINT_BETA_L + w, jks = JOINT_GAMMA_L + s, jkw = JOINT_GAMMA_L + w;
  target[jhw] = phi + alpha;
  kp[jhw] = g->kp_swing_hip;
  kd[jhw] = g->kd_hip;
  ff[jhw] = -g->kd_swing_hip_slow * (rate[hw] - alpha_rate - g->rate_feedforward * phi_rate);
  const double m_swing = g->kp_swing_hip * (target[jhw] - q[hw]) - g->kd_hip * qd[hw] + ff[jhw];
  target[jkw] = gamma;
  kp[jkw] = g->kp_swing_knee;
  kd[jkw] = g->kd_knee;
  ff[jkw] = -g->kd_swing_knee_slow * (rate[kw] - g->rate_feedforward * gamma_rate);
  /* stance hip: the torso */
  const double alpha_t = g->alpha_d + g->c_a * (g->speed - v);
  target[jhs] = q[hs] - alpha + alpha_t;
  kp[jhs] = g->kp_torso;
  kd[jhs] = g->kd_torso;
  ff[jhs] = -g->kd_torso_slow * alpha_rate - py_min(py_max(m_swing, -lim), lim);
  /* stance knee */
  const double ramp = py_max(0.0, 1.0 - phase / g->knee_ramp);
  target[jks] = c->knee_goal + (c->step_knee - c->knee_goal) * ramp;
  kp[jks] = g->kp_knee;
  kd[jks] = g->kd_knee;
  ff[jks] = -g->kd_knee_slow * rate[ks];
  /* push-off: once the centre of mass has passed over the stance tip, the stance knee extends (the lift
     the next foothold may ask for is paid before the swing tip lands) */
  if (g->push_torque > 0.0 && com > tips[2 * s]) ff[jks] -= g->push_torque;
  for (int j = 0; j < N_JOINTS; ++j) cmd[COMMAND_LIMIT + j] = lim < LIMIT_BOUND ? lim : LIMIT_BOUND;
  for (int j = 0; j < N_JOINTS; ++j)
    if (!isfinite(target[j]) || !isfinite(ff[j])) return 1;
  return 0;
}

/* The swing path alone (WalkingController.swing_path): out = [x_d, y_d, x_land], m, for the
   stance and step in c; freezes the landing point as a sample would. */
void walk_swing_path(void* state, double phase, const double* hip, const double* tips, double com, double v,
                     double* out) {
  swing_path((walk_t*)state, phase, hip, tips, com, v, out, out + 1, out + 2);
}

/* The stance knee's goal for a stance tip at (x, y), m, as a stance switch computes it
   (WalkingController.begin_step). */
double walk_knee_goal(void* state, double x, double y) { return knee_goal((walk_t*)state, x, y); }

/* The kinematics the controller reads (for the tests): out (WALK_KIN_N,) = [tips (4), hip (2), com x,
   its rate], `kinematics`' layout. */
void walk_kinematics(const void* state, const double* q, const double* qd, double* out) {
  kinematics((const walk_t*)state, q, qd, out);
}

/* Two-link inverse kinematics as the controller computes it (for the tests): out = [phi, gamma]. */
void walk_leg_ik(const void* state, double dx, double dy, double* out) {
  leg_ik((const walk_t*)state, dx, dy, out, out + 1);
}

/* The terrain's height at x as the controller looks it up (for the tests: Terrain.height_at's bits). */
double walk_terrain_height(void* state, double x) { return height((walk_t*)state, x); }

/* sizeof(walk_t), which the Python binding's ctypes type must equal (for the tests). */
long long walk_state_size(void) { return (long long)sizeof(walk_t); }
