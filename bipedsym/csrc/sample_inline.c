/* The CasADi-generated sample function (sample.c, written by bipedsym.sim.compiled at build time)
   compiled through this file: CasADi's fmin and fmax calls become inline code (about 50 library
   calls per substep otherwise, ~8 % of a sample). For ordered operands they are what x86-64
   glibc's fmin and fmax compute, the minsd and maxsd instructions (x < y ? x : y, and y when both
   are zeros), so the same bits as the library calls there; a NaN goes to the library. */
#include <math.h>
static inline double bipedsym_fmin(double x, double y) {
  return !isnan(x) && !isnan(y) ? (x < y ? x : y) : (fmin)(x, y);
}
static inline double bipedsym_fmax(double x, double y) {
  return !isnan(x) && !isnan(y) ? (x > y ? x : y) : (fmax)(x, y);
}
#define fmin(x, y) bipedsym_fmin(x, y)
#define fmax(x, y) bipedsym_fmax(x, y)
/* The generated code is not ours to keep clean: the warnings bipedsym.cbuild.WARNINGS can raise in it
   (today only work arguments it does not use; other CasADi or gcc versions may add unused variables or
   sign comparisons) are silenced here, as bipedsym.cbuild compiles CasADi's other generated files with
   -w; the lines above still warn. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#pragma GCC diagnostic ignored "-Wunused-variable"
#pragma GCC diagnostic ignored "-Wunused-but-set-variable"
#pragma GCC diagnostic ignored "-Wunused-function"
#pragma GCC diagnostic ignored "-Wsign-compare"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#include "sample.c"
#pragma GCC diagnostic pop
