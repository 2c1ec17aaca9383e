/* Python's min(a, b) and max(a, b) of floats (a unless b compares below / above it: the same choice
   on ties of signed zeros and on NaN), for the walking controller's clips, which its docstrings
   state in Python. */
#ifndef BIPEDSYM_PYMATH_H
#define BIPEDSYM_PYMATH_H

static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double py_max(double a, double b) { return b > a ? b : a; }
#endif
