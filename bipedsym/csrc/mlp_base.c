/* The LM kernels for generic x86-64 (the portable build's fallback copy). */
#define KNAME(f) f##_base
#include "mlp_kernel.h"
