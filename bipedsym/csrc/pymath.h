/* Python's float helpers, for code whose results must be what the same Python expression gives.
   py_min, py_max: Python's min(a, b), max(a, b) of floats (a unless b compares below / above it:
   the same choice on ties of signed zeros). py_hypot: math.hypot of CPython 3.11 (Modules/
   mathmodule.c, vector_norm for n = 2), not the C library's hypot, which differs in the last bit
   for some inputs and by glibc version: the walking controller's inverse kinematics was written
   against it, and the data set's bits depend on it. Needs <math.h>. */
#ifndef BIPEDSYM_PYMATH_H
#define BIPEDSYM_PYMATH_H

static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }
/* CPython 3.10/3.11 vector_norm for n = 2: lossless scaling, Veltkamp-Dekker squaring, compensated
   sums, one correction of the square root. */
static inline double py_hypot(double a, double b) {
  const double T27 = 134217729.0; /* ldexp(1.0, 27) + 1.0 */
  double vec[2], max = 0.0, x, scale, oldcsum, csum = 1.0, frac1 = 0.0, frac2 = 0.0, frac3 = 0.0;
  double t, hi, lo, h;
  int max_e, found_nan = 0;
  vec[0] = fabs(a);
  vec[1] = fabs(b);
  for (int i = 0; i < 2; ++i) {
    found_nan |= isnan(vec[i]);
    if (vec[i] > max) max = vec[i];
  }
  if (isinf(max)) return max;
  if (found_nan) return NAN;
  if (max == 0.0) return max;
  frexp(max, &max_e);
  if (max_e >= -1023) {
    scale = ldexp(1.0, -max_e);
    for (int i = 0; i < 2; ++i) {
      x = vec[i];
      x *= scale;
      t = x * T27;
      hi = t - (t - x);
      lo = x - hi;
      x = hi * hi;
      oldcsum = csum;
      csum += x;
      frac1 += (oldcsum - csum) + x;
      x = 2.0 * hi * lo;
      oldcsum = csum;
      csum += x;
      frac2 += (oldcsum - csum) + x;
      frac3 += lo * lo;
    }
    h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
    x = h;
    t = x * T27;
    hi = t - (t - x);
    lo = x - hi;
    x = -hi * hi;
    oldcsum = csum;
    csum += x;
    frac1 += (oldcsum - csum) + x;
    x = -2.0 * hi * lo;
    oldcsum = csum;
    csum += x;
    frac2 += (oldcsum - csum) + x;
    x = -lo * lo;
    oldcsum = csum;
    csum += x;
    frac3 += (oldcsum - csum) + x;
    x = csum - 1.0 + (frac1 + frac2 + frac3);
    return (h + x / (2.0 * h)) / scale;
  }
  for (int i = 0; i < 2; ++i) {
    x = vec[i];
    x /= max;
    x = x * x;
    oldcsum = csum;
    csum += x;
    frac1 += (oldcsum - csum) + x;
  }
  return max * sqrt(csum - 1.0 + frac1);
}

#endif
