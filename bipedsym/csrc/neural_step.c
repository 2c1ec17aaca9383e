/* A learned dynamics step for the compiled sample loop (bipedsym.learn.neural_sim): one sample of the
   robot predicted by a multilayer perceptron in place of the physics sample, behind the loop's
   dynamics_fn interface (sample_loop.h).

   Per sample: the inputs z = neural_inputs(x, contact, command, windows, p, cp) (CasADi-generated from
   bipedsym.learn.neural_sim: the robot-centric state, the command's PD terms and each tip's contact
   geometry, written once in Python on the ground law's own formulas); the network on (z - z_mean) /
   z_scale in float32 (ReLU hidden layers, a linear output); its outputs y * y_scale + y_mean; and
   the sample's results from them, neural_outputs(x, contact, command, windows, p, cp, y) (the next
   state, the contact state by the ground law's rules at the sample's end, the forces, the moments,
   the info row). The network's sizes and weights are data (neural_t), so one library runs any
   trained network; its work arrays are per robot (neural_work_t), so robots may run on threads. */

#include "neural_step.h"

int neural_inputs(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int neural_inputs_jacobian(const double** arg, double** res, casadi_int* iw, double* w, int mem);
int neural_outputs(const double** arg, double** res, casadi_int* iw, double* w, int mem);

/* On x86-64 the network is compiled twice, for generic x86-64 and for AVX2 (eight floats a
   vector), and the loader picks the copy the CPU runs (GCC's target_clones). Every operation is
   elementwise, one multiply and one add (no FMA contraction), so both copies give the same bits.
   (neural_layer is inlined into each copy.) */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define NEURAL_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define NEURAL_CLONES
#endif

/* out (n_out,) = b + sum_i in[i] W[i, :], the sum in the order of i for every output. Outputs go in
   blocks of NEURAL_BLOCK held in registers over the whole sum (one pass over W, none over out per
   input); the rest side by side in memory, with the same operations. */
#define NEURAL_BLOCK 32
static inline void neural_layer(casadi_int n_in, casadi_int n_out, const float* restrict W, const float* restrict b,
                                const float* restrict in, float* restrict out) {
  casadi_int j0 = 0;
  for (; j0 + NEURAL_BLOCK <= n_out; j0 += NEURAL_BLOCK) {
    float acc[NEURAL_BLOCK];
    for (int k = 0; k < NEURAL_BLOCK; ++k) acc[k] = b[j0 + k];
    for (casadi_int i = 0; i < n_in; ++i) {
      const float a = in[i];
      const float* restrict row = W + i * n_out + j0;
      for (int k = 0; k < NEURAL_BLOCK; ++k) acc[k] += a * row[k];
    }
    for (int k = 0; k < NEURAL_BLOCK; ++k) out[j0 + k] = acc[k];
  }
  if (j0 == n_out) return;
  for (casadi_int j = j0; j < n_out; ++j) out[j] = b[j];
  for (casadi_int i = 0; i < n_in; ++i) {  /* along the outputs: the sums side by side, not one after another */
    const float a = in[i];
    const float* restrict row = W + i * n_out;
    for (casadi_int j = j0; j < n_out; ++j) out[j] += a * row[j];
  }
}

/* The network on z (n_in,), into y (n_out,): hidden layers relu(h W + b), then h W + b; W of each
   layer stored (n_in_l, n_out_l) row-major, then b (n_out_l,), layer after layer in `weights`. */
NEURAL_CLONES void neural_mlp(const neural_t* net, float* h0, float* h1, const double* z, double* y) {
  const casadi_int L = net->n_layers;
  const casadi_int* sizes = net->sizes;
  const float* w = net->weights;
  for (casadi_int i = 0; i < sizes[0]; ++i) h0[i] = (float)((z[i] - net->z_mean[i]) / net->z_scale[i]);
  float* in = h0;
  float* out = h1;
  for (casadi_int l = 0; l < L; ++l) {
    const casadi_int n_in = sizes[l], n_out = sizes[l + 1];
    neural_layer(n_in, n_out, w, w + n_in * n_out, in, out);
    if (l + 1 < L)
      for (casadi_int j = 0; j < n_out; ++j) out[j] = out[j] > 0.0f ? out[j] : 0.0f;
    w += n_in * n_out + n_out;
    float* t = in;
    in = out;
    out = t;
  }
  for (casadi_int j = 0; j < sizes[L]; ++j) y[j] = (double)in[j] * net->y_scale[j] + net->y_mean[j];
}

/* The network on n rows of z (n, N_NEURAL_IN) into y (n, N_NEURAL_OUT). */
void neural_mlp_rows(const neural_t* net, float* h0, float* h1, casadi_int n, const double* z, double* y) {
  for (casadi_int i = 0; i < n; ++i) neural_mlp(net, h0, h1, z + N_NEURAL_IN * i, y + N_NEURAL_OUT * i);
}

typedef int (*generated_fn)(const double** arg, double** res, casadi_int* iw, double* w, int mem);

/* A generated function of (x, contact, command, windows, p, cp) on n rows: row i of x (N_STATE),
   contact (N_CONTACT), command (N_COMMAND) and windows (N_WINDOWS), one p and cp for all, its output
   (`width` numbers) into out + width * i. Returns 0, or nonzero if the generated code failed. */
static int rows_of(generated_fn f, casadi_int width, neural_work_t* s, casadi_int n, const double* x,
                   const double* contact, const double* command, const double* windows, const double* p,
                   const double* cp, double* out) {
  for (casadi_int i = 0; i < n; ++i) {
    s->arg[0] = x + N_STATE * i;
    s->arg[1] = contact + N_CONTACT * i;
    s->arg[2] = command + N_COMMAND * i;
    s->arg[3] = windows + N_WINDOWS * i;
    s->arg[4] = p;
    s->arg[5] = cp;
    s->res[0] = out + width * i;
    if (f(s->arg, s->res, s->iw, s->w, 0)) return 1;
  }
  return 0;
}

/* The inputs of many rows at once (training data; the same code as a step's): z (n, N_NEURAL_IN). */
int neural_inputs_rows(neural_work_t* s, casadi_int n, const double* x, const double* contact,
                       const double* command, const double* windows, const double* p, const double* cp,
                       double* z) {
  return rows_of(neural_inputs, N_NEURAL_IN, s, n, x, contact, command, windows, p, cp, z);
}

/* dz/dx of many rows, row i's (N_NEURAL_IN, N_STATE) column-major into J + N_NEURAL_IN * N_STATE * i. */
int neural_inputs_jacobian_rows(neural_work_t* s, casadi_int n, const double* x, const double* contact,
                                const double* command, const double* windows, const double* p, const double* cp,
                                double* J) {
  return rows_of(neural_inputs_jacobian, N_NEURAL_IN * N_STATE, s, n, x, contact, command, windows, p, cp, J);
}

int neural_sample(void* self, const double* x, const double* contact, const double* command,
                  const double* windows, const double* p, const double* cp, double* x_next,
                  double* contact_next, double* F, double* M, double* info) {
  neural_work_t* s = (neural_work_t*)self;
  s->refused = -1;
  s->arg[0] = x;
  s->arg[1] = contact;
  s->arg[2] = command;
  s->arg[3] = windows;
  s->arg[4] = p;
  s->arg[5] = cp;
  s->res[0] = s->z;
  if (neural_inputs(s->arg, s->res, s->iw, s->w, 0)) return DYNAMICS_FAILED;
  /* the model's domain: every input within the range it was trained on, widened (neural_t's z_low,
     z_high); outside it the network extrapolates, and the run ends naming the input */
  for (casadi_int i = 0; i < N_NEURAL_IN; ++i)
    if (!(s->net->z_low[i] <= s->z[i] && s->z[i] <= s->net->z_high[i])) {
      s->refused = i;
      return DYNAMICS_OUT_OF_DOMAIN;
    }
  neural_mlp(s->net, s->h0, s->h1, s->z, s->y);
  s->arg[6] = s->y;
  s->res[0] = x_next;
  s->res[1] = contact_next;
  s->res[2] = F;
  s->res[3] = M;
  s->res[4] = info;
  /* CasADi's nonzero is a failure, never DYNAMICS_OUT_OF_DOMAIN (the domain is checked above) */
  return neural_outputs(s->arg, s->res, s->iw, s->w, 0) ? DYNAMICS_FAILED : DYNAMICS_OK;
}

long long neural_work_size(void) { return (long long)sizeof(neural_work_t); }
long long neural_net_size(void) { return (long long)sizeof(neural_t); }
