/* acouman generated code: |P|^2 at many points for one set of phases, for the simulated
 * rig (acouman.simrig.surface.surface_abs2, whose numpy code is the reference). Do not edit;
 * run `acouman codegen`. The field model of acouman.field: piston directivity 2 J1(s)/s as a
 * polynomial in sin^2 theta (coefficients from the caller, highest power first), the front
 * half-space, disabled transducers silent. Double precision in every build. */
#include <math.h>
#include "acouman_common.h"

typedef acouman_real real;

/* sin and cos of n values at once, in double whatever the build's precision: reduction by
 * multiples of pi/2 (Cody-Waite, pi/2 split in three parts whose products with the multiple
 * are exact below 2^20 quadrants) and Taylor polynomials on [-pi/4, pi/4] by Horner's rule.
 * Fixed operations, no library call: the same bits on every IEEE machine, about 1 ulp, and
 * the loop vectorises. Phases and k d in acouman are far below 2^20 pi/2. */
static const double SIN_C[10] = {1.0, -0.16666666666666666, 0.008333333333333333, -0.0001984126984126984, 2.7557319223985893e-06, -2.505210838544172e-08, 1.6059043836821613e-10, -7.647163731819816e-13, 2.8114572543455206e-15, -8.22063524662433e-18};
static const double COS_C[11] = {1.0, -0.5, 0.041666666666666664, -0.001388888888888889, 2.48015873015873e-05, -2.755731922398589e-07, 2.08767569878681e-09, -1.1470745597729725e-11, 4.779477332387385e-14, -1.5619206968586225e-16, 4.110317623312165e-19};
static inline void sincos1(double xv, double* s, double* c) {
  const double two_over_pi = 0.63661977236758134308, p1 = 1.57079632673412561417e+00,
               p2 = 6.07710050630396597660e-11, p3 = 2.02226624871116645580e-21;
  double q = rint(xv * two_over_pi);
  double r = ((xv - q * p1) - q * p2) - q * p3, r2 = r * r, ps = SIN_C[9], pc = COS_C[10];
  long quad = (long)q & 3;
  int m;
  for (m = 8; m >= 0; --m) ps = ps * r2 + SIN_C[m];
  for (m = 9; m >= 0; --m) pc = pc * r2 + COS_C[m];
  ps *= r;
  *s = quad == 0 ? ps : quad == 1 ? pc : quad == 2 ? -ps : -pc;
  *c = quad == 0 ? pc : quad == 1 ? -ps : quad == 2 ? -pc : ps;
}

static void sincos_n(int n, const real* x, real* s, real* c) {
  int j;
  for (j = 0; j < n; ++j) { double sv, cv; sincos1((double)x[j], &sv, &cv); s[j] = (real)sv; c[j] = (real)cv; }
}

static void sincos_d(int n, const double* x, double* s, double* c) {
  int j;
  for (j = 0; j < n; ++j) sincos1(x[j], s + j, c + j);
}


/* |P|^2 (Pa^2) at K points for N phases (rad). The geometry comes as columns: geo holds the
 * transducers' x, y, z and the normals' x, y, z, N values each; live is 1 for an enabled
 * transducer and 0 for a disabled one. Returns 0, or ACOUMAN_COINCIDENT with the point's index
 * in *bad_point when a point lies within 1 um of a transducer. */
int acouman_surface_abs2(int K, int N, const double* geo, const double* live, double k, double P0, int nc,
                         const double* coef, const double* phi, const double* pts, double* out,
                         int* bad_point) {
  double amp[N], kd[N], sg[N], s[N], c[N], ep[N], eq[N];
  const double *px = geo, *py = geo + N, *pz = geo + 2L * N, *nx = geo + 3L * N, *ny = geo + 4L * N,
               *nz = geo + 5L * N;
  int kk, j, m;
  *bad_point = -1;
  sincos_d(N, phi, eq, ep);
  for (kk = 0; kk < K; ++kk) {
    const double x0 = pts[3L * kk], x1 = pts[3L * kk + 1], x2 = pts[3L * kk + 2];
    double a0 = 0, a1 = 0, a2 = 0, a3 = 0, b0 = 0, b1 = 0, b2 = 0, b3 = 0;
    int close = 0;
    for (j = 0; j < N; ++j) {
      double rx = x0 - px[j], ry = x1 - py[j], rz = x2 - pz[j];
      double d2 = rx * rx + ry * ry + rz * rz, cz = rx * nx[j] + ry * ny[j] + rz * nz[j];
      double q = cz * cz / d2, d = sqrt(d2);
      close += d2 < 1e-12;
      sg[j] = 1.0 - (q < 1.0 ? q : 1.0);  /* sin^2 theta */
      kd[j] = k * d;
      amp[j] = live[j] * (double)(cz > 0.0) * (P0 / d);
    }
    if (close) { *bad_point = kk; return ACOUMAN_COINCIDENT; }
    for (j = 0; j < N; ++j) c[j] = coef[0];
    for (m = 1; m < nc; ++m) {
      double cm = coef[m];
      for (j = 0; j < N; ++j) c[j] = c[j] * sg[j] + cm;
    }
    for (j = 0; j < N; ++j) amp[j] *= c[j];
    sincos_d(N, kd, s, c);
    for (j = 0; j + 4 <= N; j += 4) {
      a0 += amp[j] * (c[j] * ep[j] - s[j] * eq[j]); b0 += amp[j] * (c[j] * eq[j] + s[j] * ep[j]);
      a1 += amp[j + 1] * (c[j + 1] * ep[j + 1] - s[j + 1] * eq[j + 1]);
      b1 += amp[j + 1] * (c[j + 1] * eq[j + 1] + s[j + 1] * ep[j + 1]);
      a2 += amp[j + 2] * (c[j + 2] * ep[j + 2] - s[j + 2] * eq[j + 2]);
      b2 += amp[j + 2] * (c[j + 2] * eq[j + 2] + s[j + 2] * ep[j + 2]);
      a3 += amp[j + 3] * (c[j + 3] * ep[j + 3] - s[j + 3] * eq[j + 3]);
      b3 += amp[j + 3] * (c[j + 3] * eq[j + 3] + s[j + 3] * ep[j + 3]);
    }
    for (; j < N; ++j) { a0 += amp[j] * (c[j] * ep[j] - s[j] * eq[j]); b0 += amp[j] * (c[j] * eq[j] + s[j] * ep[j]); }
    a0 = (a0 + a2) + (a1 + a3);
    b0 = (b0 + b2) + (b1 + b3);
    out[kk] = a0 * a0 + b0 * b0;
  }
  return 0;
}
