/* The LM kernels for AVX-512F: only its gram is called (mlp_dispatch.c); the other kernels' time is
   in exp and memory, not in vector width. */
#pragma GCC target("avx512f")
#define KNAME(f) f##_avx512
#include "mlp_kernel.h"
