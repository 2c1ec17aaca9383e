/* A controller of your own, in C, for bipedsym's compiled sample loop (examples/c_controller.py builds and
   runs it). It has the `control_fn` signature of bipedsym/csrc/sample_loop.h and writes the (N_COMMAND,)
   command of layout.h, the header bipedsym generates from bipedsym.sim.vector_field: a PD law per joint
   (beta_L, beta_R, gamma_L, gamma_R) whose targets sway about a posture. */
#include <math.h>

#include "layout.h"

/* The controller's state, one per robot: Python owns it (a ctypes.Structure of the same fields) and hands
   its address to the loop. */
typedef struct {
  double base[N_JOINTS];  /* the posture's joint angles, rad */
  double amplitude[N_JOINTS];  /* rad */
  double omega[N_JOINTS];  /* rad/s */
  double phase[N_JOINTS];  /* rad */
  double kp, kd;  /* N m/rad, N m s/rad */
} sway_t;

/* Called once per sample with the state at time t, s: q (N_Q,) and qd (N_Q,) in the paper's order
   (x0, y0, alpha, beta_L, beta_R, gamma_L, gamma_R). Returns 0, or nonzero when it has no valid command
   (the run then ends, its outcome saying so). */
int sway(void* state, double t, const double* q, const double* qd, double* command) {
  const sway_t* s = (const sway_t*)state;
  (void)q;
  (void)qd;
  for (int j = 0; j < N_JOINTS; ++j) {
    command[COMMAND_TARGET + j] = s->base[j] + s->amplitude[j] * sin(s->omega[j] * t + s->phase[j]);
    command[COMMAND_KP + j] = s->kp;
    command[COMMAND_KD + j] = s->kd;
    command[COMMAND_FEEDFORWARD + j] = 0.0;
    command[COMMAND_LIMIT + j] = LIMIT_BOUND; /* no moment limit */
  }
  return 0;
}
