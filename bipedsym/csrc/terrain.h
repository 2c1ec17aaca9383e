/* The terrain lookups of the compiled code, on the ground's polyline `pts` (n points x0 y0 x1 y1 ...,
   x strictly increasing; bipedsym.sim.ground.Terrain): the same searches and the same operations as
   Terrain.segment_index, Terrain.window_start and ground.line_height, so the same bits. */
#ifndef BIPEDSYM_TERRAIN_H
#define BIPEDSYM_TERRAIN_H

/* bisect.bisect_right over the points' x: the first i with x < x_i. */
static inline long long terrain_bisect_right(const double* pts, long long n, double x) {
  long long lo = 0, hi = n;
  while (lo < hi) {
    const long long mid = (lo + hi) / 2;
    if (x < pts[2 * mid]) hi = mid; else lo = mid + 1;
  }
  return lo;
}

/* bisect.bisect_left over the points' x: the first i with x <= x_i. */
static inline long long terrain_bisect_left(const double* pts, long long n, double x) {
  long long lo = 0, hi = n;
  while (lo < hi) {
    const long long mid = (lo + hi) / 2;
    if (pts[2 * mid] < x) lo = mid + 1; else hi = mid;
  }
  return lo;
}

/* Terrain.segment_index: the segment [x_i, x_i+1] under x, the end segments extended (0 .. n - 2). */
static inline long long terrain_segment(const double* pts, long long n, double x) {
  long long i = terrain_bisect_right(pts, n, x) - 1;
  i = i < 0 ? 0 : i;
  return i > n - 2 ? n - 2 : i;
}

/* ground.line_height: the height at x of the line through points i and i + 1. */
static inline double terrain_line_height(const double* pts, long long i, double x) {
  const double x0 = pts[2 * i], y0 = pts[2 * i + 1];
  return y0 + (pts[2 * i + 3] - y0) * (x - x0) / (pts[2 * i + 2] - x0);
}

/* Terrain.height_at: the ground's height at x. */
static inline double terrain_height(const double* pts, long long n, double x) {
  return terrain_line_height(pts, terrain_segment(pts, n, x), x);
}

/* Terrain.window_start: the first of the `window` points the contact law of a tip at x reads. */
static inline long long terrain_window_start(const double* pts, long long n, long long window, double x) {
  long long i = terrain_bisect_right(pts, n, x) - 2;
  i = i < 0 ? 0 : i;
  return i > n - window ? n - window : i;
}

#endif
