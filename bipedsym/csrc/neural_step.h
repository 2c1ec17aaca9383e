/* The learned dynamics step (neural_step.c): a dynamics_fn of the compiled sample loop. Its structs
   (neural_t: the network; neural_work_t: one robot's work arrays) are declared in neural_state.h,
   generated from the field lists of bipedsym.learn.neural_sim, as are N_NEURAL_IN and N_NEURAL_OUT. */
#ifndef BIPEDSYM_NEURAL_STEP_H
#define BIPEDSYM_NEURAL_STEP_H

#include "sample_loop.h"
#include "neural_state.h"

/* The network on the inputs z (N_NEURAL_IN,) into the outputs y (N_NEURAL_OUT,), through the float
   buffers h0, h1 (each the widest layer). */
void neural_mlp(const neural_t* net, float* h0, float* h1, const double* z, double* y);

/* The network on n rows of z (n, N_NEURAL_IN) into y (n, N_NEURAL_OUT). */
void neural_mlp_rows(const neural_t* net, float* h0, float* h1, casadi_int n, const double* z, double* y);

/* The learned step as a dynamics_fn (sample_loop.h); `self` is a neural_work_t. */
int neural_sample(void* self, const double* x, const double* contact, const double* command,
                  const double* windows, const double* p, const double* cp, double* x_next,
                  double* contact_next, double* F, double* M, double* info);

int neural_inputs_rows(neural_work_t* s, casadi_int n, const double* x, const double* contact,
                       const double* command, const double* windows, const double* p, const double* cp,
                       double* z);

int neural_inputs_jacobian_rows(neural_work_t* s, casadi_int n, const double* x, const double* contact,
                                const double* command, const double* windows, const double* p, const double* cp,
                                double* J);

/* sizeof(neural_work_t), sizeof(neural_t): the Python binding's ctypes types must equal them (tests). */
long long neural_work_size(void);
long long neural_net_size(void);

#endif
