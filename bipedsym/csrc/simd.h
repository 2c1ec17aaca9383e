/* GCC vector types of VW doubles and their helpers, shared by the LM kernels (mlp_kernel.h, VW 4)
   and the rollout kernel (rollout_kernel.h, VW 4 or 8) and by vexp.h's exp: vd (VW doubles), vi
   (VW long longs, the comparisons' masks), loadv, storev (unaligned), splatv, selectv (a ? b by
   bit masks, as every instruction set vectorises it). The includer defines VW first.

   The helpers are always inlined: each instruction-set copy of a kernel must compile them for its
   own registers (a call between copies would pass the vectors by two different ABIs). */
#ifndef BIPEDSYM_SIMD_H
#define BIPEDSYM_SIMD_H

#include <string.h>

#define VINLINE static inline __attribute__((always_inline))
#if VW == 8
typedef double vd __attribute__((vector_size(64)));
typedef long long vi __attribute__((vector_size(64)));
#define SPLAT(x) ((vd){x, x, x, x, x, x, x, x})
#elif VW == 4
typedef double vd __attribute__((vector_size(32)));
typedef long long vi __attribute__((vector_size(32)));
#define SPLAT(x) ((vd){x, x, x, x})
#else
#error "simd.h: define VW, the doubles per vector, as 4 or 8"
#endif
VINLINE vd loadv(const double* p) { vd v; memcpy(&v, p, sizeof v); return v; }
VINLINE void storev(double* p, vd v) { memcpy(p, &v, sizeof v); }
VINLINE vd splatv(double x) { return SPLAT(x); }
VINLINE vd selectv(vi mask, vd a, vd b) { return (vd)(((vi)a & mask) | ((vi)b & ~mask)); }

#endif
