/* acouman generated code: the pairwise geometry of the triangle controller's clearance test
 * and of the assembly planner's repulsion (acouman.control.planar, acouman.control.assembly,
 * whose numpy code is the reference). Do not edit; run `acouman codegen`. Every product and
 * sum is rounded as numpy rounds it, one operation at a time (no fused multiply-adds: ISO C
 * mode), so that the two agree bit for bit. Double precision in every build. */
#include <math.h>

/* The largest of an object's three edge-line distances (p - v_k) . n_k, in the order k = 0, 1, 2
 * (numpy.maximum's). V and N: 6 values per object, (vertex or normal k, x/y). */
static double edge_distance(double px, double py, const double* V, const double* N) {
  double d = (px - V[0]) * N[0] + (py - V[1]) * N[1], e;
  e = (px - V[2]) * N[2] + (py - V[3]) * N[3];
  if (e > d || e != e) d = e;
  e = (px - V[4]) * N[4] + (py - V[5]) * N[5];
  if (e > d || e != e) d = e;
  return d;
}

/* TriangleController._clear_many: for each of the a objects rows[r] and each of its m table
 * points P (a, m, 2), ok[r, q] = 1 when the point lies at least `clearance` outside the
 * outline (V, N: (n, 3, 2)) of every neighbour j != rows[r] that is known (fin[j]), whose
 * centroid lies within `near` of the object's (est: (n, 3)) and, when `pairs` (n, n) is not
 * NULL, with pairs[rows[r], j] set. */
void acouman_clearance(int a, int m, int n, const long* rows, const double* P, const double* est,
                       const unsigned char* fin, const unsigned char* pairs, const double* V, const double* N,
                       double clearance, double near, unsigned char* ok) {
  int r, q, j;
  for (r = 0; r < a; ++r) {
    const long i = rows[r];
    const double* Pr = P + 2L * m * r;
    unsigned char* okr = ok + (long)m * r;
    for (q = 0; q < m; ++q) okr[q] = 1;
    for (j = 0; j < n; ++j) {
      double gx, gy;
      if (j == i || !fin[j] || (pairs && !pairs[(long)n * i + j])) continue;
      gx = est[3L * j] - est[3L * i];
      gy = est[3L * j + 1] - est[3L * i + 1];
      if (!(sqrt(gx * gx + gy * gy) <= near)) continue;
      for (q = 0; q < m; ++q)
        if (edge_distance(Pr[2 * q], Pr[2 * q + 1], V + 6L * j, N + 6L * j) < clearance) okr[q] = 0;
    }
  }
}

/* AssemblySupervisor._pair_terms: the repulsion rep[i, j] (n, n, 2) of object i from object j
 * and whether each object is clear to turn (clear, n). e: poses (n, 3), zero where unknown;
 * known, turning, waiting: per object; targets (n, 3); V, N: outlines (n, 3, 2). R: the
 * circumradius; centroids: the thesis's term instead of the outlines'; range_w, range_g: the
 * repulsion's range for waiting objects and for those heading for their goals (goal_rep: the
 * latter repelled at all); vmax: the cap of one pair's term; swirl: its share across. */
void acouman_pair_terms(int n, const double* e, const unsigned char* known, const unsigned char* turning,
                        const unsigned char* waiting, const double* targets, const double* V, const double* N,
                        double R, double cr, int centroids, double range_w, double range_g, int goal_rep,
                        double vmax, double swirl, double* rep, unsigned char* clear) {
  int i, j, k, q;
  for (i = 0; i < n; ++i) {
    clear[i] = 1;
    for (j = 0; j < n; ++j) {
      double dx, dy, D, sd, rx = 0.0, ry = 0.0;
      rep[2L * (n * i + j)] = 0.0;
      rep[2L * (n * i + j) + 1] = 0.0;
      if (i == j || !known[i] || !known[j]) continue;
      dx = e[3L * i] - e[3L * j];
      dy = e[3L * i + 1] - e[3L * j + 1];
      D = sqrt(dx * dx + dy * dy);
      sd = edge_distance(e[3L * i], e[3L * i + 1], V + 6L * j, N + 6L * j);  /* centre i, outline j */
      if (D <= 2 * R && sd < R) clear[i] = 0;
      if (!(cr > 0) || !(waiting[i] || goal_rep) || !(waiting[i] || waiting[j])) continue;
      if (centroids) {
        double dd = D > 1e-3 ? D : 1e-3;
        double d3 = pow(dd, 3.0);
        rx = cr * dx / d3;
        ry = cr * dy / d3;
      } else {
        const double rng = waiting[i] ? range_w : range_g;
        double gap, g, mag, Dm;
        if (turning[i] && turning[j]) {
          gap = D - 2 * R;
        } else if (turning[i]) {
          gap = sd - R;
        } else if (turning[j]) {
          gap = edge_distance(e[3L * j], e[3L * j + 1], V + 6L * i, N + 6L * i) - R;
        } else {  /* the outlines' separation: each edge of one against the other's vertices */
          const int a[2] = {i, j}, b[2] = {j, i};
          int s;
          gap = -INFINITY;
          for (s = 0; s < 2; ++s) {
            const double *VA = V + 6L * a[s], *NA = N + 6L * a[s], *VB = V + 6L * b[s];
            double best = -INFINITY;
            for (k = 0; k < 3; ++k) {
              double lo = INFINITY;
              for (q = 0; q < 3; ++q) {
                double t = (VB[2 * q] - VA[2 * k]) * NA[2 * k] + (VB[2 * q + 1] - VA[2 * k + 1]) * NA[2 * k + 1];
                if (t < lo || t != t) lo = t;
              }
              if (lo > best || lo != lo) best = lo;
            }
            if (best > gap || best != best) gap = best;
          }
        }
        if (!(D <= 2 * R + rng) || !(gap < rng)) continue;
        g = gap > 0.5e-3 ? gap : 0.5e-3;
        mag = cr * (1 / (g * g) - 1 / (rng * rng));
        if (vmax < mag) mag = vmax;
        Dm = D > 1e-6 ? D : 1e-6;
        rx = mag * dx / Dm;
        ry = mag * dy / Dm;
      }
      if (swirl > 0) {
        const double wx = targets[3L * i] - e[3L * i], wy = targets[3L * i + 1] - e[3L * i + 1];
        if (rx * wx + ry * wy < 0) {
          const double ax = -ry, ay = rx, side = (ax * wx + ay * wy) >= 0 ? 1.0 : -1.0;
          rx = rx + swirl * (side * ax);
          ry = ry + swirl * (side * ay);
        }
      }
      rep[2L * (n * i + j)] = rx;
      rep[2L * (n * i + j) + 1] = ry;
    }
  }
}
