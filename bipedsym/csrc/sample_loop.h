/* The interfaces of simulate's compiled loop (sample_loop.c): what a controller and a dynamics step
   implement to run inside it. The structs (sample_rows_t, sample_loop_t, physics_work_t) are
   declared in loop_state.h, generated from the field lists of bipedsym.sim.compiled, so Python's
   ctypes types and C cannot disagree; layout.h gives every vector's size and offsets. */
#ifndef BIPEDSYM_SAMPLE_LOOP_H
#define BIPEDSYM_SAMPLE_LOOP_H

#include "layout.h"

typedef long long int casadi_int;

/* A controller compiled to C: writes the command (N_COMMAND,) for time t, s, and the state q (N_Q,),
   qd (N_Q,); returns 0, or nonzero when it has no valid command (the loop stops before the sample).
   walking.c's walk_control is one. */
typedef int (*control_fn)(void* state, double t, const double* q, const double* qd, double* command);

/* One sample of the dynamics, SAMPLE_DT long: from the state x (N_STATE,), the contact state
   (N_CONTACT,), the command (N_COMMAND,), the terrain windows (N_WINDOWS,), the robot's parameters
   p (N_PARAMS,) and the ground's cp (N_CP,) to the next state and contact state, the interval's mean
   tip forces F (N_FORCES,) and joint moments M (N_JOINTS,), and the info row (N_INFO,: the deepest
   penetration and sliding per tip, the tips' x at the end). Returns DYNAMICS_OK; DYNAMICS_FAILED if
   it failed; DYNAMICS_OUT_OF_DOMAIN if the state, contact or command lies outside what it can step
   (a learned step's domain: the sample is not taken, and the run ends there). `physics_sample` (the
   generated sample function) is one; a learned step (neural_step.c) implements the same. The
   return codes (DYNAMICS_, NEXT_, LOOP_) are loop_state.h's, generated from the tables of
   bipedsym.sim.compiled (DynamicsCode, NextCode, LoopCode). */
typedef int (*dynamics_fn)(void* self, const double* x, const double* contact, const double* command,
                           const double* windows, const double* p, const double* cp, double* x_next,
                           double* contact_next, double* F, double* M, double* info);

#include "loop_state.h"

/* The physics as a dynamics_fn: the generated sample function on the work arrays in `self`
   (a physics_work_t). */
int physics_sample(void* self, const double* x, const double* contact, const double* command,
                   const double* windows, const double* p, const double* cp, double* x_next,
                   double* contact_next, double* F, double* M, double* info);

/* A control_fn that holds the (N_COMMAND,) command `state` points at (sample_loop.c). */
int hold_control(void* state, double t, const double* q, const double* qd, double* cmd);

/* The library's entry points (sample_loop.c, which documents each; bound by bipedsym.sim.compiled). */
int sample_batch(int n, int nthreads, const double** in, double** out);
int sample_next(sample_rows_t* r);
int sample_loop(sample_loop_t* L);
void sample_loop_batch(int n, int nthreads, sample_loop_t** loops, int* codes);
long long sample_rows_size(void);
long long sample_loop_size(void);
long long physics_work_size(void);

#endif
