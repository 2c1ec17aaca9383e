/* simulate's compiled sample loop (bipedsym.sim.compiled), around the CasADi-generated sample function
   `sample` (one sample period: every substep, the contact switching; sample_inline.c):
   sample_batch (B robots' samples side by side on OpenMP threads), sample_next (one robot stepped in
   place in its run's arrays) and sample_loop / sample_loop_batch (a controller compiled to C, the
   sample, the stop checks and the terrain windows, many samples per call, one robot or many). */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "sample_loop.h"
#include "terrain.h"

int sample(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int sample_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

int sample_batch(int n, int nthreads, const double** in, double** out) {
  static const int size_in[SAMPLE_N_IN] = SAMPLE_SIZES_IN;
  static const int size_out[SAMPLE_N_OUT] = SAMPLE_SIZES_OUT;
  casadi_int n_arg, n_res, n_iw, n_w;
  sample_work(&n_arg, &n_res, &n_iw, &n_w);
  int err = 0;
  #pragma omp parallel num_threads(nthreads) reduction(|:err)
  {
    casadi_int* iw = malloc(sizeof(casadi_int) * (n_iw > 0 ? n_iw : 1));
    double* w = malloc(sizeof(double) * (n_w > 0 ? n_w : 1));
    /* the generated function uses arg[] and res[] beyond its own inputs as scratch for nested calls */
    const double** arg = malloc(sizeof(double*) * (n_arg > SAMPLE_N_IN ? n_arg : SAMPLE_N_IN));
    double** res = malloc(sizeof(double*) * (n_res > SAMPLE_N_OUT ? n_res : SAMPLE_N_OUT));
    #pragma omp for schedule(static)
    for (int i = 0; i < n; ++i) {
      for (int k = 0; k < SAMPLE_N_IN; ++k) arg[k] = in[k] + (casadi_int)size_in[k] * i;
      for (int k = 0; k < SAMPLE_N_OUT; ++k) res[k] = out[k] + (casadi_int)size_out[k] * i;
      err |= sample(arg, res, iw, w, 0);
    }
    free(iw);
    free(w);
    free(arg);
    free(res);
  }
  return err;
}

int physics_sample(void* self, const double* x, const double* contact, const double* command,
                   const double* windows, const double* p, const double* cp, double* x_next,
                   double* contact_next, double* F, double* M, double* info) {
  const physics_work_t* s = (const physics_work_t*)self;
  const double** arg = s->arg;
  double** res = s->res;
  arg[0] = x;
  arg[1] = contact;
  arg[2] = command;
  arg[3] = windows;
  arg[4] = p;
  arg[5] = cp;
  res[0] = x_next;
  res[1] = contact_next;
  res[2] = F;
  res[3] = M;
  res[4] = info;
  /* only OK or FAILED: OUT_OF_DOMAIN is a learned step's */
  return sample(arg, res, s->iw, s->w, 0) ? DYNAMICS_FAILED : DYNAMICS_OK;
}

/* One robot, in place in a run's arrays: sample k = r->k by r's dynamics reads rows k of x (n + 1,
   N_STATE) and contact (n + 1, N_CONTACT), writes their rows k + 1 and rows k of F, M (n, 4) and
   info (n, N_INFO), then advances r->k (and, if r->commands, copies the command into its row k).
   The sample index lives here, not in an argument: each argument ctypes converts costs about as
   much as the rest of a sample's Python bookkeeping.
   Returns NEXT_OK; NEXT_NON_FINITE if the new state has a non-finite entry (the sample is still
   counted); NEXT_FAILED if the dynamics failed, NEXT_NO_ROWS if k is outside [0, n),
   NEXT_OUT_OF_DOMAIN if the dynamics refused the sample's start as outside its domain (none of these
   counted). */
int sample_next(sample_rows_t* r) {
  const casadi_int k = r->k;
  if (k < 0 || k >= r->n) return NEXT_NO_ROWS;
  double* x_next = r->x + N_STATE * (k + 1);
  const int e = r->dynamics(r->dynamics_state, r->x + N_STATE * k, r->contact + N_CONTACT * k, r->command, r->windows,
                            r->p, r->cp, x_next, r->contact + N_CONTACT * (k + 1), r->F + N_FORCES * k,
                            r->M + N_JOINTS * k, r->info + N_INFO * k);
  if (e == DYNAMICS_OUT_OF_DOMAIN) return NEXT_OUT_OF_DOMAIN;
  if (e) return NEXT_FAILED;
  if (r->commands) memcpy(r->commands + N_COMMAND * k, r->command, sizeof(double) * N_COMMAND);
  r->k = k + 1;
  for (int i = 0; i < N_STATE; ++i)
    if (!isfinite(x_next[i])) return NEXT_NON_FINITE;
  return NEXT_OK;
}

/* simulate's loop for one robot and a compiled controller (`SampleLoop`, a sample_loop_t): per
   sample k, the controller at t = k sample_dt on row k, `sample_next`, the stop conditions of
   _Stopper.check in its order, and the terrain windows of the tips' new positions, until
   rows->k == k_end or a stop. */

/* Terrain.window_start */
static casadi_int window_start(const sample_loop_t* L, double x) {
  return terrain_window_start(L->terrain, L->n_points, WINDOW, x);
}

/* Whether _Stopper.check ends the run after the sample whose new state is x and info row info. */
static int stops(const sample_loop_t* L, const double* x, const double* info) {
  const double* xs = L->terrain;
  const casadi_int last = L->n_points - WINDOW, iL = L->iL, iR = L->iR;
  const double tip_L = info[INFO_TIP_X_L], tip_R = info[INFO_TIP_X_R];
  if (info[INFO_PENETRATION_L] > L->max_penetration || info[INFO_PENETRATION_R] > L->max_penetration) return 1;
  if (0 < iL && iL < last && !(xs[2 * iL] <= tip_L && tip_L <= xs[2 * (iL + WINDOW - 1)])) return 1;
  if (0 < iR && iR < last && !(xs[2 * iR] <= tip_R && tip_R <= xs[2 * (iR + WINDOW - 1)])) return 1;
  const double* q = x + STATE_Q;
  const double height = q[Q_Y0] - terrain_height(xs, L->n_points, q[Q_X0]);
  if (height < L->min_height) return 1;
  if (fabs(q[Q_ALPHA]) > L->max_tilt) return 1;
  return 0;
}

/* Returns LOOP_DONE at k_end; LOOP_FAILED if the generated code failed or the rows ran out;
   LOOP_STOPPED if the run stops after sample rows->k - 1 (rows->k rows taken: _Stopper.check says
   how); LOOP_NO_COMMAND if the controller gave no command for sample rows->k (not taken);
   LOOP_OUT_OF_DOMAIN if the dynamics refused sample rows->k's start as outside its domain (not
   taken). */
int sample_loop(sample_loop_t* L) {
  sample_rows_t* r = L->rows;
  while (r->k < L->k_end) {
    const casadi_int k = r->k;
    const double* x = r->x + N_STATE * k;
    if (L->control(L->control_state, (double)k * L->sample_dt, x + STATE_Q, x + STATE_QD, L->command))
      return LOOP_NO_COMMAND;
    const int err = sample_next(r);
    if (err == NEXT_OUT_OF_DOMAIN) return LOOP_OUT_OF_DOMAIN;
    if (err == NEXT_FAILED || err == NEXT_NO_ROWS) return LOOP_FAILED;
    if (err == NEXT_NON_FINITE || stops(L, x + N_STATE, r->info + N_INFO * k)) return LOOP_STOPPED;
    const double* info = r->info + N_INFO * k;
    const casadi_int jL = window_start(L, info[INFO_TIP_X_L]), jR = window_start(L, info[INFO_TIP_X_R]);
    if (jL != L->iL || jR != L->iR) {
      memcpy(L->windows, L->terrain + 2 * jL, sizeof(double) * 2 * WINDOW);
      memcpy(L->windows + 2 * WINDOW, L->terrain + 2 * jR, sizeof(double) * 2 * WINDOW);
      L->iL = jL;
      L->iR = jR;
    }
  }
  return LOOP_DONE;
}

/* A controller that holds one command (`bipedsym.sim.run.Simulator`): `state` points at the
   (N_COMMAND,) command, copied for every sample; the time and the state are not read. */
int hold_control(void* state, double t, const double* q, const double* qd, double* cmd) {
  (void)t;
  (void)q;
  (void)qd;
  memcpy(cmd, state, sizeof(double) * N_COMMAND);
  return 0;
}

/* Many robots' loops side by side (`LoopBatch`): robot i's `sample_loop` on one of `nthreads`
   OpenMP threads, its return in codes[i]. Each loop has its own rows, work arrays and controller
   state, so a robot's samples are the same bits as when it runs alone. Dynamic scheduling: robots
   that stop early leave their thread to the others. */
void sample_loop_batch(int n, int nthreads, sample_loop_t** loops, int* codes) {
  #pragma omp parallel for num_threads(nthreads) schedule(dynamic, 1)
  for (int i = 0; i < n; ++i) codes[i] = sample_loop(loops[i]);
}

/* sizeof of the loop's structs (for the tests: the Python binding's ctypes types must equal them). */
long long sample_rows_size(void) { return (long long)sizeof(sample_rows_t); }
long long sample_loop_size(void) { return (long long)sizeof(sample_loop_t); }
long long physics_work_size(void) { return (long long)sizeof(physics_work_t); }
