"""C templates rendered around the CasADi-generated criterion functions.

The Levenberg-Marquardt driver is the same algorithm as :func:`acouman.solvers.solve_lm`
(same start, damping rule, stopping rule and statuses); it differs in one point: R1 of (3.17)
is obtained by the Cholesky factorisation of ``J J' + mu I``, which yields the same upper
triangular factor as the QR of the stacked matrix (3.14-3.16) with about half the flops,
and the Gram matrix ``J J'`` is formed once per accepted step, not once per damping value.
"""

from __future__ import annotations

#: Bumped whenever a template changes: part of every problem hash.
TEMPLATE_VERSION = 5

COMMON_H = r"""/* acouman generated code: shared declarations. Do not edit; run `acouman codegen`. */
#ifndef ACOUMAN_COMMON_H
#define ACOUMAN_COMMON_H
#ifndef casadi_real
#define casadi_real @REAL@
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif
typedef casadi_real acouman_real;
#define ACOUMAN_CONVERGED 0
#define ACOUMAN_STATIONARY 1
#define ACOUMAN_SMALL_STEP 2
#define ACOUMAN_MAX_ITERATIONS 3
#define ACOUMAN_BAD_WORKSPACE (-1)
#define ACOUMAN_NOT_POSITIVE_DEFINITE (-2)
#define ACOUMAN_UNREACHABLE (-3)
#define ACOUMAN_NOT_FINITE (-4)
#define ACOUMAN_COINCIDENT (-5)
#define ACOUMAN_OUT_OF_RANGE (-6)
#endif
"""

#: sin and cos in fixed operations, shared by the LM files and the plant's kernel.
SINCOS_C = r"""/* sin and cos of n values at once, in double whatever the build's precision: reduction by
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

"""

LM_C = r"""/* acouman generated code: Levenberg-Marquardt with the kernel trick for criterion `@NAME@`.
 * Do not edit; run `acouman codegen`. Problem hash @HASH@. */
#include <math.h>
#include <string.h>
#include "acouman_common.h"
#include "@NAME@.h"

#define NF @NF@
#define NT @NT@
#define NO @NO@
#define NR @NR@
#define FN acouman_@NAME@
#define SZ_ARG acouman_@NAME@_SZ_ARG
#define SZ_RES acouman_@NAME@_SZ_RES
#define SZ_IW acouman_@NAME@_SZ_IW
#define SZ_W acouman_@NAME@_SZ_W

#if @FLOAT@
#define R_SQRT sqrtf
#define R_FABS fabsf
#else
#define R_SQRT sqrt
#define R_FABS fabs
#endif

typedef acouman_real real;

/* One point: features z[2NF] (re..., im...), targets t[NT], options o[NO] ->
 * residuals r[NR] and the dense feature Jacobian jf[NR x 2NF], column-major. */
int acouman_@NAME@_point(const real* z, const real* t, const real* o, real k, real* r, real* jf) {
  const real* arg[SZ_ARG > 4 ? SZ_ARG : 4];
  real* res[SZ_RES > 2 ? SZ_RES : 2];
  casadi_int iw[SZ_IW + 1];
  real w[SZ_W + 1];
  arg[0] = z; arg[1] = t; arg[2] = o; arg[3] = &k;
  res[0] = r; res[1] = jf;
  return FN(arg, res, iw, w, 0);
}

long acouman_@NAME@_lm_work_size(int K, int N) {
  long n = (long)K * NR;
  return 2L * N + 4L * K * NF * N + 2 * n + 4L * K * NR * NF + n * N + 2 * n * n + n + 3L * N;
}

@SINCOS@/* Sums with eight independent accumulators: breaks the add-latency chain and lets the
 * compiler vectorise without reassociation flags (-ffast-math is not used). */
static real sum8(int n, const real* x) {
  real a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, a6 = 0, a7 = 0;
  int j = 0;
  for (; j + 8 <= n; j += 8) {
    a0 += x[j]; a1 += x[j + 1]; a2 += x[j + 2]; a3 += x[j + 3];
    a4 += x[j + 4]; a5 += x[j + 5]; a6 += x[j + 6]; a7 += x[j + 7];
  }
  for (; j < n; ++j) a0 += x[j];
  return ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7));
}

static real dot8(int n, const real* x, const real* y) {
  real a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, a6 = 0, a7 = 0;
  int j = 0;
  for (; j + 8 <= n; j += 8) {
    a0 += x[j] * y[j]; a1 += x[j + 1] * y[j + 1]; a2 += x[j + 2] * y[j + 2]; a3 += x[j + 3] * y[j + 3];
    a4 += x[j + 4] * y[j + 4]; a5 += x[j + 5] * y[j + 5]; a6 += x[j + 6] * y[j + 6]; a7 += x[j + 7] * y[j + 7];
  }
  for (; j < n; ++j) a0 += x[j] * y[j];
  return ((a0 + a4) + (a1 + a5)) + ((a2 + a6) + (a3 + a7));
}

/* Field features, residuals and feature Jacobians at phases phi; keeps W = rows .* exp(j phi). */
static void evaluate(int K, int N, const real* rre, const real* rim, const real* phi,
                     const real* t, const real* o, real k, real* c, real* s,
                     real* wre, real* wim, real* r, real* jf) {
  int j, kk, f;
  real z[2 * NF];
  sincos_n(N, phi, s, c);
  for (kk = 0; kk < K; ++kk) {
    for (f = 0; f < NF; ++f) {
      long off = ((long)kk * NF + f) * N;
      const real* a = rre + off;
      const real* b = rim + off;
      real* pr = wre + off;
      real* pi = wim + off;
      for (j = 0; j < N; ++j) {
        pr[j] = a[j] * c[j] - b[j] * s[j];
        pi[j] = a[j] * s[j] + b[j] * c[j];
      }
      z[f] = sum8(N, pr); z[NF + f] = sum8(N, pi);
    }
    acouman_@NAME@_point(z, t + (long)kk * NT, o, k, r + (long)kk * NR, jf + (long)kk * NR * 2 * NF);
  }
}

/* J = dr/dFre * (-Im W) + dr/dFim * Re W, row-major (n x N). */
static void jacobian(int K, int N, const real* wre, const real* wim, const real* jf, real* J) {
  int kk, i, f, j;
  for (kk = 0; kk < K; ++kk) {
    const real* jk = jf + (long)kk * NR * 2 * NF;
    for (i = 0; i < NR; ++i) {
      real* row = J + ((long)kk * NR + i) * N;
      for (j = 0; j < N; ++j) row[j] = 0;
      for (f = 0; f < NF; ++f) {
        real a = -jk[(long)f * NR + i];
        real b = jk[(long)(NF + f) * NR + i];
        const real* pi = wim + ((long)kk * NF + f) * N;
        const real* pr = wre + ((long)kk * NF + f) * N;
        for (j = 0; j < N; ++j) row[j] += a * pi[j] + b * pr[j];
      }
    }
  }
}

static void gram(int n, int N, const real* J, real* G) {
  int a, b;
  for (a = 0; a < n; ++a) {
    for (b = a; b < n; ++b) {
      real acc = dot8(N, J + (long)a * N, J + (long)b * N);
      G[a * n + b] = acc; G[b * n + a] = acc;
    }
  }
}

/* Upper Cholesky factor of A (n x n, row-major) in place: A = U' U. */
static int cholesky(int n, real* A) {
  int i, j, p;
  for (j = 0; j < n; ++j) {
    real d = A[j * n + j];
    for (p = 0; p < j; ++p) d -= A[p * n + j] * A[p * n + j];
    if (!(d > 0)) return -1;
    d = R_SQRT(d);
    A[j * n + j] = d;
    for (i = j + 1; i < n; ++i) {
      real v = A[j * n + i];
      for (p = 0; p < j; ++p) v -= A[p * n + j] * A[p * n + i];
      A[j * n + i] = v / d;
    }
  }
  return 0;
}

/* y = (U'U)^-1 r. */
static void chol_solve(int n, const real* U, const real* r, real* y) {
  int i, p;
  for (i = 0; i < n; ++i) {
    real v = r[i];
    for (p = 0; p < i; ++p) v -= U[p * n + i] * y[p];
    y[i] = v / U[i * n + i];
  }
  for (i = n - 1; i >= 0; --i) {
    real v = y[i];
    for (p = i + 1; p < n; ++p) v -= U[i * n + p] * y[p];
    y[i] = v / U[i * n + i];
  }
}

static real absmax(int n, const real* x) {
  real m = 0;
  int i;
  for (i = 0; i < n; ++i) { real a = R_FABS(x[i]); if (a > m) m = a; }
  return m;
}

static real dot(int n, const real* x, const real* y) {
  real acc = 0;
  int i;
  for (i = 0; i < n; ++i) acc += x[i] * y[i];
  return acc;
}

static int lm_core(int K, int N, const real* rre, const real* rim, const real* t, const real* o,
                   real k, const real* phi0, real* phi, real* r_out, int max_iter, real tol,
                   real mu0, real gtol, real xtol, int* iterations, int* evaluations,
                   real* work, long work_len) {
  long n = (long)K * NR;
  int status = ACOUMAN_MAX_ITERATIONS, it = 0, evals = 0;
  long KFN = (long)K * NF * N, KJ = (long)K * NR * 2 * NF;
  real *c, *s, *wre, *wim, *wre2, *wim2, *r, *r2, *jf, *jf2, *J, *G, *A, *y, *g, *step, *phi2, *tmp;
  real mu, nu = 2, cost, cost2;
  long i, j;
  if (work_len < acouman_@NAME@_lm_work_size(K, N)) return ACOUMAN_BAD_WORKSPACE;
  c = work; s = c + N; wre = s + N; wim = wre + KFN; wre2 = wim + KFN; wim2 = wre2 + KFN;
  r = wim2 + KFN; r2 = r + n; jf = r2 + n; jf2 = jf + KJ; J = jf2 + KJ; G = J + n * N;
  A = G + n * n; y = A + n * n; g = y + n; step = g + N; phi2 = step + N;

  memcpy(phi, phi0, sizeof(real) * N);
  evaluate(K, N, rre, rim, phi, t, o, k, c, s, wre, wim, r, jf); ++evals;
  jacobian(K, N, wre, wim, jf, J);
  gram((int)n, N, J, G);
  if (mu0 > 0) {
    mu = mu0;
  } else {
    real dmax = 1e-12;
    for (i = 0; i < n; ++i) if (G[i * n + i] > dmax) dmax = G[i * n + i];
    mu = (real)1e-3 * dmax;
  }
  cost = (real)0.5 * dot((int)n, r, r);
  while (it < max_iter) {
    real pred, rho, snorm;
    if (absmax((int)n, r) <= tol) { status = ACOUMAN_CONVERGED; break; }
    for (j = 0; j < N; ++j) g[j] = 0;
    for (i = 0; i < n; ++i) { real ri = r[i]; const real* row = J + i * N; for (j = 0; j < N; ++j) g[j] += row[j] * ri; }
    if (absmax(N, g) <= gtol) { status = ACOUMAN_STATIONARY; break; }
    ++it;
    memcpy(A, G, sizeof(real) * n * n);
    for (i = 0; i < n; ++i) A[i * n + i] += mu;
    if (cholesky((int)n, A) != 0) { status = ACOUMAN_NOT_POSITIVE_DEFINITE; break; }
    chol_solve((int)n, A, r, y);
    for (j = 0; j < N; ++j) step[j] = 0;
    for (i = 0; i < n; ++i) { real yi = y[i]; const real* row = J + i * N; for (j = 0; j < N; ++j) step[j] -= row[j] * yi; }
    snorm = R_SQRT(dot8(N, step, step));
    if (snorm <= xtol) { status = ACOUMAN_SMALL_STEP; break; }
    for (j = 0; j < N; ++j) phi2[j] = phi[j] + step[j];
    evaluate(K, N, rre, rim, phi2, t, o, k, c, s, wre2, wim2, r2, jf2); ++evals;
    cost2 = (real)0.5 * dot((int)n, r2, r2);
    pred = (real)0.5 * (mu * dot8(N, step, step) - dot8(N, step, g));
    rho = pred > 0 ? (cost - cost2) / pred : -1;
    if (rho > 0) {
      real q = 2 * rho - 1, f;
      memcpy(phi, phi2, sizeof(real) * N);
      tmp = wre; wre = wre2; wre2 = tmp;
      tmp = wim; wim = wim2; wim2 = tmp;
      tmp = r; r = r2; r2 = tmp;
      tmp = jf; jf = jf2; jf2 = tmp;
      cost = cost2;
      /* the loop ends here (converged, or out of iterations): the new point's J and G are not needed */
      if (absmax((int)n, r) <= tol) { status = ACOUMAN_CONVERGED; break; }
      if (it >= max_iter) break;
      jacobian(K, N, wre, wim, jf, J);
      gram((int)n, N, J, G);
      f = 1 - q * q * q;
      mu *= f > (real)(1.0 / 3.0) ? f : (real)(1.0 / 3.0);
      nu = 2;
    } else {
      mu *= nu;
      nu *= 2;
    }
  }
  if (status == ACOUMAN_MAX_ITERATIONS && absmax((int)n, r) <= tol) status = ACOUMAN_CONVERGED;
  memcpy(r_out, r, sizeof(real) * n);
  *iterations = it;
  *evaluations = evals;
  return status;
}

int acouman_@NAME@_lm(int K, int N, const real* rre, const real* rim, const real* t, const real* o,
                      real k, const real* phi0, real* phi, real* r_out, int max_iter, real tol,
                      real mu0, real gtol, real xtol, int* iterations, int* evaluations,
                      real* work, long work_len) {
  return lm_core(K, N, rre, rim, t, o, k, phi0, phi, r_out, max_iter, tol, mu0, gtol, xtol,
                 iterations, evaluations, work, work_len);
}

/* ------------------------------------------------------------------ field shaping end to end
 * Propagators (exact piston directivity, only the derivatives this criterion needs), the
 * reachability check, the LM iterations, the achieved field and the whole-degree phases in one
 * call: the same formulas as acouman.field.propagators, acouman.problems.FieldProblem and
 * acouman.phases.quantise_phases. The geometry is computed in double in every build. */

/* Features of acouman.field.FEATURES: p px py pz pxx pyy pzz pxy pxz pyz. */
static const int FEAT[NF] = {@FEAT@};
/* Which of the six second derivatives the criterion needs (xx yy zz xy xz yz). */
@NEED@
#define ORDER @ORDER@

/* J_n(s) / s^n for n = 1, 2, 3 as polynomials in s^2: the power series
 * sum_m (-1)^m (s/2)^(2m) / (2^n m! (m+n)!), finite at s = 0, evaluated by Horner's rule in a
 * fixed order (the same bits on every IEEE machine). With s = ka sin(theta) <= ka, 17 terms
 * reach the double's round-off for ka <= 4 (the 40 kHz, 5 mm piston has ka = 3.66) and 26
 * terms for ka <= 8; larger pistons are refused (ACOUMAN_OUT_OF_RANGE). */
#define BESSEL_TERMS 26
static const double BJ1[BESSEL_TERMS] = {0.5, -0.0625, 0.0026041666666666665, -5.425347222222222e-05, 6.781684027777778e-07, -5.651403356481481e-09, 3.363930569334215e-11, -1.5017547184527747e-13, 5.214426105738801e-16, -1.4484516960385557e-18, 3.2919356728148996e-21, -6.234726653058522e-24, 9.991549123491221e-27, -1.3724655389411017e-29, 1.6338875463584545e-32, -1.7019661941233902e-35, 1.564307163716351e-38, -1.2780287285264307e-41, 9.342315267006072e-45, -6.146260044082942e-48, 3.658488121477942e-51, -1.9797013644361157e-54, 9.781133223498595e-58, -4.4298610613671176e-61, 1.845775442236299e-64, -7.099136316293458e-68};
static const double BJ2[BESSEL_TERMS] = {0.125, -0.010416666666666666, 0.0003255208333333333, -5.4253472222222224e-06, 5.651403356481482e-08, -4.0367166832010584e-10, 2.1024566058338843e-12, -8.343081769182082e-15, 2.6072130528694005e-17, -6.583871345629799e-20, 1.3716398636728748e-22, -2.397971789637893e-25, 3.5684104012468646e-28, -4.574885129803673e-31, 5.10589858237017e-34, -5.0057829238923235e-37, 4.345297676989864e-40, -3.363233496122186e-43, 2.335578816751518e-46, -1.4633952485911768e-49, 8.314745730631686e-53, -4.303698618339382e-56, 2.037736088228874e-59, -8.859722122734235e-63, 3.549568158146729e-66, -1.3146548733876772e-69};
static const double BJ3[BESSEL_TERMS] = {0.020833333333333332, -0.0013020833333333333, 3.255208333333333e-05, -4.5211226851851854e-07, 4.0367166832010585e-09, -2.5229479270006615e-11, 1.1680314476854914e-13, -4.171540884591041e-16, 1.1850968422133638e-18, -2.7432797273457494e-21, 5.275537937203364e-24, -8.564184962992475e-27, 1.1894701337489549e-29, -1.4296516030636477e-32, 1.501734877167697e-35, -1.3904952566367566e-38, 1.1434993886815433e-41, -8.408083740305465e-45, 5.560901944646472e-48, -3.325898292252674e-51, 1.8075534197025406e-54, -8.966038788207045e-58, 4.075472176457748e-61, -1.7037927159104298e-64, 6.5732743669383866e-68, -2.347597988192281e-71};
/* The three ratios at n values of s at once (Horner's rule over each; the loops over the values
 * vectorise). */
static void bessel_ratios(int n, const double* s, int terms, double* r1, double* r2, double* r3) {
  int m, j;
  for (j = 0; j < n; ++j) { r1[j] = BJ1[terms - 1]; r2[j] = BJ2[terms - 1]; r3[j] = BJ3[terms - 1]; }
  for (m = terms - 2; m >= 0; --m) {
    double c1 = BJ1[m], c2 = BJ2[m], c3 = BJ3[m];
    for (j = 0; j < n; ++j) {
      double q = s[j] * s[j];
      r1[j] = r1[j] * q + c1;
      if (ORDER >= 1) r2[j] = r2[j] * q + c2;
      if (ORDER >= 2) r3[j] = r3[j] * q + c3;
    }
  }
}

long acouman_@NAME@_shape_work_size(int K, int N) {
  return acouman_@NAME@_lm_work_size(K, N) + 2L * K * NF * N + 6L * K * N;
}

/* Rows of the criterion's features (K x NF x N) and of P, dP/dx, dP/dy (K x 3 x N), re and im.
 * Returns the first point that coincides with a transducer, or -1. Every step is a loop over
 * the transducers without branches (a dead transducer, disabled or with the point behind or
 * level with its face, gets 1/d = 0 and so a zero propagator, as in acouman.field): the loops
 * vectorise. */
#define SECOND(IDX, A, B, DELTA)                                                                  \
  if (NEED_##IDX) {                                                                              \
    for (j = 0; j < N; ++j) {                                                                    \
      double id = ID[j], id2 = id * id, i4 = id2 * id2, i6 = i4 * id2, c = C[j];                 \
      double ra = R##A[j], rb = R##B[j], na = nrm[3L * j + A], nb = nrm[3L * j + B];             \
      double gre = GR[j], gim = GI[j];                                                           \
      double hs = -2.0 * na * nb * id2 + 4.0 * c * (na * rb + ra * nb) * i4 + 2.0 * c * c * DELTA * i4 \
                  - 8.0 * c * c * ra * rb * i6;                                                  \
      double e = ra * rb * id2, f = (DELTA - e) * id;                                            \
      double g1r = gre * (-id) - gim * k, g1i = gre * k + gim * (-id);                           \
      double sqr = id * id - k * k + id * id, sqi = -id * k + k * (-id);                         \
      double g2r = gre * sqr - gim * sqi, g2i = gre * sqi + gim * sqr;                           \
      double hgr = g2r * e + g1r * f, hgi = g2i * e + g1i * f;                                   \
      double rha = ra * id, rhb = rb * id, gsa = GS##A[j], gsb = GS##B[j];                       \
      double D = DD[j], Ds = DS[j], Dss = DSS[j];                                                \
      double t_r = Dss * gsa * gsb * gre + Ds * hs * gre + Ds * (gsa * (g1r * rhb) + (g1r * rha) * gsb) + D * hgr; \
      double t_i = Dss * gsa * gsb * gim + Ds * hs * gim + Ds * (gsa * (g1i * rhb) + (g1i * rha) * gsb) + D * hgi; \
      VR[(4 + IDX) * N + j] = P0 * t_r; VI[(4 + IDX) * N + j] = P0 * t_i;                        \
    }                                                                                            \
  }

static int rows_of(int K, int N, const double* pos, const double* nrm, const int* enabled, double k,
                   double ka, double P0, const double* pts, real* rre, real* rim, real* fre, real* fim) {
  double R0[N], R1[N], R2[N], C[N], ID[N], SV[N], KD[N], SK[N], CK[N], B1[N], B2[N], B3[N];
  double DD[N], DS[N], DSS[N], GR[N], GI[N], GS0[N], GS1[N], GS2[N], VR[10 * N], VI[10 * N];
  int kk, j, f, terms = ka <= 4.0 ? 17 : BESSEL_TERMS;
  const double ka2 = ka * ka, ka4 = ka * ka * ka * ka;
  for (j = 0; j < 10 * N; ++j) { VR[j] = 0.0; VI[j] = 0.0; }
  for (kk = 0; kk < K; ++kk) {
    const double x0 = pts[3L * kk], x1 = pts[3L * kk + 1], x2 = pts[3L * kk + 2];
    int close = 0;
    for (j = 0; j < N; ++j) {
      double r0 = x0 - pos[3L * j], r1 = x1 - pos[3L * j + 1], r2 = x2 - pos[3L * j + 2];
      double d2 = r0 * r0 + r1 * r1 + r2 * r2;
      double c = r0 * nrm[3L * j] + r1 * nrm[3L * j + 1] + r2 * nrm[3L * j + 2];
      double d = sqrt(d2), id = (enabled[j] && c > 0.0) ? 1.0 / d : 0.0, cos2 = c * c * (id * id);
      if (cos2 > 1.0) cos2 = 1.0;
      close += d2 < 1e-12;
      R0[j] = r0; R1[j] = r1; R2[j] = r2; C[j] = c; ID[j] = id;
      SV[j] = ka * sqrt(1.0 - cos2);
      KD[j] = k * d;
    }
    if (close) return kk;
    bessel_ratios(N, SV, terms, B1, B2, B3);
    sincos_d(N, KD, SK, CK);
    for (j = 0; j < N; ++j) {
      double id = ID[j], D = 2.0 * B1[j], gre = CK[j] * id, gim = SK[j] * id;
      DD[j] = D; GR[j] = gre; GI[j] = gim;
      VR[j] = P0 * gre * D; VI[j] = P0 * gim * D;
    }
    if (ORDER >= 1) {
      for (j = 0; j < N; ++j) {
        double id = ID[j], id2 = id * id, c = C[j], w = 2.0 * c * id2, D = DD[j], Ds = -ka2 * B2[j];
        double pgr = P0 * GR[j], pgi = P0 * GI[j];
        double gs0 = w * (c * R0[j] * id2 - nrm[3L * j]), gs1 = w * (c * R1[j] * id2 - nrm[3L * j + 1]);
        double gs2 = w * (c * R2[j] * id2 - nrm[3L * j + 2]);
        double h0 = R0[j] * id, h1 = R1[j] * id, h2 = R2[j] * id;
        double e0 = Ds * gs0 - D * id * h0, m0 = k * D * h0;
        double e1 = Ds * gs1 - D * id * h1, m1 = k * D * h1;
        double e2 = Ds * gs2 - D * id * h2, m2 = k * D * h2;
        DS[j] = Ds; DSS[j] = 0.5 * ka4 * B3[j]; GS0[j] = gs0; GS1[j] = gs1; GS2[j] = gs2;
        VR[N + j] = pgr * e0 - pgi * m0; VI[N + j] = pgr * m0 + pgi * e0;
        VR[2 * N + j] = pgr * e1 - pgi * m1; VI[2 * N + j] = pgr * m1 + pgi * e1;
        VR[3 * N + j] = pgr * e2 - pgi * m2; VI[3 * N + j] = pgr * m2 + pgi * e2;
      }
    }
    if (ORDER >= 2) {
      SECOND(0, 0, 0, 1.0)
      SECOND(1, 1, 1, 1.0)
      SECOND(2, 2, 2, 1.0)
      SECOND(3, 0, 1, 0.0)
      SECOND(4, 0, 2, 0.0)
      SECOND(5, 1, 2, 0.0)
    }
    for (f = 0; f < NF; ++f) {
      real* a = rre + ((long)kk * NF + f) * N;
      real* b = rim + ((long)kk * NF + f) * N;
      const double* va = VR + (long)FEAT[f] * N;
      const double* vb = VI + (long)FEAT[f] * N;
      for (j = 0; j < N; ++j) { a[j] = (real)va[j]; b[j] = (real)vb[j]; }
    }
    for (f = 0; f < 3; ++f) {
      real* a = fre + ((long)kk * 3 + f) * N;
      real* b = fim + ((long)kk * 3 + f) * N;
      for (j = 0; j < N; ++j) { a[j] = (real)VR[(long)f * N + j]; b[j] = (real)VI[(long)f * N + j]; }
    }
  }
  return -1;
}
#undef SECOND

/* The criterion's propagator rows alone (for tests against acouman.field.propagators). */
int acouman_@NAME@_rows(int K, int N, const double* pos, const double* nrm, const int* enabled, double k,
                        double ka, double P0, const double* pts, real* rre, real* rim, real* fre, real* fim) {
  if (!(ka <= 8.0)) return ACOUMAN_OUT_OF_RANGE;
  return rows_of(K, N, pos, nrm, enabled, k, ka, P0, pts, rre, rim, fre, fim) < 0 ? 0 : ACOUMAN_COINCIDENT;
}

int acouman_@NAME@_shape(int K, int N, const double* pos, const double* nrm, const int* enabled, double k,
                         double ka, double P0, const double* pts, const real* t, const real* o,
                         const real* phi0, int max_iter, real tol, real mu0, real gtol, real xtol,
                         real* phi, int* deg, real* achieved, real* reach, real* r_out,
                         int* iterations, int* evaluations, int* bad_point, real* work, long work_len) {
  long KFN = (long)K * NF * N, n = (long)K * NR, lw = acouman_@NAME@_lm_work_size(K, N);
  real *rre, *rim, *fre, *fim, *c, *s;
  int kk, j, status, bad;
  *iterations = 0; *evaluations = 0; *bad_point = -1;
  if (work_len < acouman_@NAME@_shape_work_size(K, N)) return ACOUMAN_BAD_WORKSPACE;
  if (!(ka <= 8.0)) return ACOUMAN_OUT_OF_RANGE;
  rre = work + lw; rim = rre + KFN; fre = rim + KFN; fim = fre + 3L * K * N;
  bad = rows_of(K, N, pos, nrm, enabled, k, ka, P0, pts, rre, rim, fre, fim);
  if (bad >= 0) { *bad_point = bad; return ACOUMAN_COINCIDENT; }
  for (kk = 0; kk < K; ++kk) {  /* the best any phases can do: one focus (FieldProblem._validate) */
    double am = 0.0, gx = 0.0, gy = 0.0, rg;
    for (j = 0; j < N; ++j) {
      long o0 = ((long)kk * 3) * N + j, o1 = o0 + N, o2 = o1 + N;
      double a0 = fre[o0], b0 = fim[o0], a1 = fre[o1], b1 = fim[o1], a2 = fre[o2], b2 = fim[o2];
      am += sqrt(a0 * a0 + b0 * b0);
      gx += sqrt(a1 * a1 + b1 * b1);
      gy += sqrt(a2 * a2 + b2 * b2);
    }
    rg = 2.0 * am * (gx > gy ? gx : gy);
    reach[2 * kk] = (real)am; reach[2 * kk + 1] = (real)rg;
    if (!(am > 0.0)) { *bad_point = kk; return ACOUMAN_UNREACHABLE; }
@CHECKS@
  }
  status = lm_core(K, N, rre, rim, t, o, (real)k, phi0, phi, r_out, max_iter, tol, mu0, gtol, xtol,
                   iterations, evaluations, work, lw);
  if (status < 0) return status;
  for (j = 0; j < N; ++j) if (!isfinite(phi[j])) return ACOUMAN_NOT_FINITE;
  for (j = 0; j < n; ++j) if (!isfinite(r_out[j])) return ACOUMAN_NOT_FINITE;
  c = work; s = c + N;  /* the LM's scratch is free again */
  sincos_n(N, phi, s, c);
  for (kk = 0; kk < K; ++kk) {
    real v[6];
    int q;
    for (q = 0; q < 3; ++q) {
      const real* a = fre + ((long)kk * 3 + q) * N;
      const real* b = fim + ((long)kk * 3 + q) * N;
      real pr = 0, pi = 0;
      for (j = 0; j < N; ++j) { pr += a[j] * c[j] - b[j] * s[j]; pi += a[j] * s[j] + b[j] * c[j]; }
      v[2 * q] = pr; v[2 * q + 1] = pi;
    }
    achieved[3 * kk] = (real)sqrt((double)v[0] * (double)v[0] + (double)v[1] * (double)v[1]);  /* not libm's hypot: its bits differ between machines */
    achieved[3 * kk + 1] = 2 * (v[0] * v[2] + v[1] * v[3]);
    achieved[3 * kk + 2] = 2 * (v[0] * v[4] + v[1] * v[5]);
  }
  for (j = 0; j < N; ++j) {  /* acouman.phases.quantise_phases: rint(degrees(mod(phi, 2 pi))) % 360 */
    const double two_pi = 6.283185307179586;
    double wv = fmod((double)phi[j], two_pi);
    if (wv < 0) wv += two_pi;
    deg[j] = (int)((long)rint(wv * (180.0 / 3.141592653589793)) % 360);
  }
  return status;
}
"""

DRIVER_C = r"""/* acouman generated code: a stand-alone driver for cross-checking builds (e.g. under
 * qemu-aarch64). Reads a problem from a binary file, runs one criterion's point function and
 * its LM solve, and prints every output with 17 significant digits. Do not edit. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "acouman_common.h"

typedef acouman_real real;
@DECLS@

static int read_all(FILE* fp, void* buf, size_t n) { return fread(buf, 1, n, fp) == n ? 0 : -1; }

int main(int argc, char** argv) {
  /* file layout (little-endian, doubles): int32 name_len, name, int32 K, N, NF, NT, NO, NR,
   * max_iter, then doubles rows_re[K*NF*N], rows_im[K*NF*N], targets[K*NT], options[NO], k,
   * phi0[N], tol, z[2*NF] (one point-function input), then targets[NT] for it, then for the
   * end-to-end shaping call points[K*3], positions[N*3], normals[N*3], enabled[N], ka, P0 */
  FILE* fp;
  int name_len, K, N, NF, NT, NO, NR, max_iter, i, status, it = 0, ev = 0;
  char name[128];
  double *buf, k, tol, *geo;
  int en[1024];
  real *rre, *rim, *t, *o, *phi0, *phi, *r, *work, *z, *zt, *pr, *pj;
  long nd, off = 0, wl;
  if (argc != 2) { fprintf(stderr, "usage: %s INPUT.bin\n", argv[0]); return 2; }
  fp = fopen(argv[1], "rb");
  if (!fp) { perror(argv[1]); return 2; }
  if (read_all(fp, &name_len, 4) || name_len <= 0 || name_len > 120 || read_all(fp, name, name_len)) return 3;
  name[name_len] = 0;
  if (read_all(fp, &K, 4) || read_all(fp, &N, 4) || read_all(fp, &NF, 4) || read_all(fp, &NT, 4) ||
      read_all(fp, &NO, 4) || read_all(fp, &NR, 4) || read_all(fp, &max_iter, 4)) return 3;
  nd = 2L * K * NF * N + (long)K * NT + NO + 1 + N + 1 + 2L * NF + NT + 3L * K + 7L * N + 2;
  buf = (double*)malloc(sizeof(double) * nd);
  if (read_all(fp, buf, sizeof(double) * nd)) return 3;
  fclose(fp);
  rre = (real*)malloc(sizeof(real) * nd);
  for (i = 0; i < nd; ++i) rre[i] = (real)buf[i];
  rim = rre + (long)K * NF * N; t = rim + (long)K * NF * N; o = t + (long)K * NT;
  k = buf[2L * K * NF * N + (long)K * NT + NO];
  phi0 = o + NO + 1; tol = buf[2L * K * NF * N + (long)K * NT + NO + 1 + N];
  z = phi0 + N + 1; zt = z + 2 * NF;
  geo = buf + (zt - rre) + NT;  /* the geometry stays double in every build */
  for (i = 0; i < N; ++i) en[i < 1024 ? i : 1023] = geo[3L * K + 6L * N + i] != 0.0;
  phi = (real*)malloc(sizeof(real) * N);
  r = (real*)malloc(sizeof(real) * K * NR);
  pr = (real*)malloc(sizeof(real) * NR);
  pj = (real*)malloc(sizeof(real) * NR * 2 * NF);
  (void)off;
@DISPATCH@
  fprintf(stderr, "unknown criterion %s\n", name);
  return 4;
}
"""

DRIVER_CASE = r"""  if (strcmp(name, "@NAME@") == 0) {
    acouman_@NAME@_point(z, zt, o, (real)k, pr, pj);
    for (i = 0; i < NR; ++i) printf("point_r %.17g\n", (double)pr[i]);
    for (i = 0; i < NR * 2 * NF; ++i) printf("point_j %.17g\n", (double)pj[i]);
    wl = acouman_@NAME@_lm_work_size(K, N);
    work = (real*)malloc(sizeof(real) * wl);
    status = acouman_@NAME@_lm(K, N, rre, rim, t, o, (real)k, phi0, phi, r, max_iter, (real)tol,
                               0, (real)1e-12, (real)1e-10, &it, &ev, work, wl);
    printf("status %d\niterations %d\nevaluations %d\n", status, it, ev);
    for (i = 0; i < K * NR; ++i) printf("lm_r %.17g\n", (double)r[i]);
    for (i = 0; i < N; ++i) printf("lm_phi %.17g\n", (double)phi[i]);
    if (N <= 1024) {
      int *deg = (int*)malloc(sizeof(int) * N), bad = -1;
      real *ach = (real*)malloc(sizeof(real) * 3 * K), *reach = (real*)malloc(sizeof(real) * 2 * K);
      wl = acouman_@NAME@_shape_work_size(K, N);
      work = (real*)realloc(work, sizeof(real) * wl);
      status = acouman_@NAME@_shape(K, N, geo + 3L * K, geo + 3L * K + 3L * N, en, k, geo[3L * K + 7L * N],
                                    geo[3L * K + 7L * N + 1], geo, t, o, phi0, max_iter, (real)tol, 0,
                                    (real)1e-12, (real)1e-10, phi, deg, ach, reach, r, &it, &ev, &bad, work, wl);
      printf("shape_status %d\nshape_iterations %d\n", status, it);
      for (i = 0; i < N; ++i) printf("shape_phi %.17g\n", (double)phi[i]);
      for (i = 0; i < N; ++i) printf("shape_deg %d\n", deg[i]);
      for (i = 0; i < 3 * K; ++i) printf("shape_ach %.17g\n", (double)ach[i]);
    }
    return 0;
  }
"""

DRIVER_DECL = r"""int acouman_@NAME@_point(const real*, const real*, const real*, real, real*, real*);
long acouman_@NAME@_lm_work_size(int, int);
int acouman_@NAME@_lm(int, int, const real*, const real*, const real*, const real*, real, const real*,
                      real*, real*, int, real, real, real, real, int*, int*, real*, long);
long acouman_@NAME@_shape_work_size(int, int);
int acouman_@NAME@_shape(int, int, const double*, const double*, const int*, double, double, double,
                         const double*, const real*, const real*, const real*, int, real, real, real, real,
                         real*, int*, real*, real*, real*, int*, int*, int*, real*, long);"""

#: The simulated rig's |P|^2 at many points for one set of phases (acouman.simrig.surface).
PLANT_C = r"""/* acouman generated code: |P|^2 at many points for one set of phases, for the simulated
 * rig (acouman.simrig.surface.surface_abs2, whose numpy code is the reference). Do not edit;
 * run `acouman codegen`. The field model of acouman.field: piston directivity 2 J1(s)/s as a
 * polynomial in sin^2 theta (coefficients from the caller, highest power first), the front
 * half-space, disabled transducers silent. Double precision in every build. */
#include <math.h>
#include "acouman_common.h"

typedef acouman_real real;

@SINCOS@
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
"""


#: Reachability checks of :meth:`acouman.problems.FieldProblem._validate`, per target column.
CHECK_AMPLITUDE = r"""    if ((double)t[(long)kk * NT + @COL@] > am) { *bad_point = kk; return ACOUMAN_UNREACHABLE; }"""
CHECK_GRADIENT = r"""    if (sqrt((double)t[(long)kk * NT + @GX@] * (double)t[(long)kk * NT + @GX@]
             + (double)t[(long)kk * NT + @GY@] * (double)t[(long)kk * NT + @GY@]) > rg) {
      *bad_point = kk; return ACOUMAN_UNREACHABLE;
    }"""


PLANNER_C = r"""/* acouman generated code: the pairwise geometry of the triangle controller's clearance test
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
"""


def render(template: str, **values: object) -> str:
    """Substitute ``@KEY@`` placeholders; every placeholder must be given."""
    out = template
    for key, val in values.items():
        out = out.replace(f"@{key}@", str(val))
    if "@" in out.replace("@{", ""):
        import re

        left = re.findall(r"@[A-Z_]+@", out)
        if left:
            raise ValueError(f"unrendered placeholders {left}")
    return out
