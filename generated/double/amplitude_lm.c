/* acouman generated code: Levenberg-Marquardt with the kernel trick for criterion `amplitude`.
 * Do not edit; run `acouman codegen`. Problem hash 41fd558ce0cf7ae59a58ab01cbb2768182619a1ded820c9cd0bfb19c87877969. */
#include <math.h>
#include <string.h>
#include "acouman_common.h"
#include "amplitude.h"

#define NF 1
#define NT 1
#define NO 0
#define NR 1
#define FN acouman_amplitude
#define SZ_ARG acouman_amplitude_SZ_ARG
#define SZ_RES acouman_amplitude_SZ_RES
#define SZ_IW acouman_amplitude_SZ_IW
#define SZ_W acouman_amplitude_SZ_W

#if 0
#define R_SQRT sqrtf
#define R_FABS fabsf
#else
#define R_SQRT sqrt
#define R_FABS fabs
#endif

typedef acouman_real real;

/* One point: features z[2NF] (re..., im...), targets t[NT], options o[NO] ->
 * residuals r[NR] and the dense feature Jacobian jf[NR x 2NF], column-major. */
int acouman_amplitude_point(const real* z, const real* t, const real* o, real k, real* r, real* jf) {
  const real* arg[SZ_ARG > 4 ? SZ_ARG : 4];
  real* res[SZ_RES > 2 ? SZ_RES : 2];
  casadi_int iw[SZ_IW + 1];
  real w[SZ_W + 1];
  arg[0] = z; arg[1] = t; arg[2] = o; arg[3] = &k;
  res[0] = r; res[1] = jf;
  return FN(arg, res, iw, w, 0);
}

long acouman_amplitude_lm_work_size(int K, int N) {
  long n = (long)K * NR;
  return 2L * N + 4L * K * NF * N + 2 * n + 4L * K * NR * NF + n * N + 2 * n * n + n + 3L * N;
}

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

/* Sums with eight independent accumulators: breaks the add-latency chain and lets the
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
    acouman_amplitude_point(z, t + (long)kk * NT, o, k, r + (long)kk * NR, jf + (long)kk * NR * 2 * NF);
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
  if (work_len < acouman_amplitude_lm_work_size(K, N)) return ACOUMAN_BAD_WORKSPACE;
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

int acouman_amplitude_lm(int K, int N, const real* rre, const real* rim, const real* t, const real* o,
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
static const int FEAT[NF] = {0};
/* Which of the six second derivatives the criterion needs (xx yy zz xy xz yz). */
#define NEED_0 0
#define NEED_1 0
#define NEED_2 0
#define NEED_3 0
#define NEED_4 0
#define NEED_5 0
#define ORDER 1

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

long acouman_amplitude_shape_work_size(int K, int N) {
  return acouman_amplitude_lm_work_size(K, N) + 2L * K * NF * N + 6L * K * N;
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
int acouman_amplitude_rows(int K, int N, const double* pos, const double* nrm, const int* enabled, double k,
                        double ka, double P0, const double* pts, real* rre, real* rim, real* fre, real* fim) {
  if (!(ka <= 8.0)) return ACOUMAN_OUT_OF_RANGE;
  return rows_of(K, N, pos, nrm, enabled, k, ka, P0, pts, rre, rim, fre, fim) < 0 ? 0 : ACOUMAN_COINCIDENT;
}

int acouman_amplitude_shape(int K, int N, const double* pos, const double* nrm, const int* enabled, double k,
                         double ka, double P0, const double* pts, const real* t, const real* o,
                         const real* phi0, int max_iter, real tol, real mu0, real gtol, real xtol,
                         real* phi, int* deg, real* achieved, real* reach, real* r_out,
                         int* iterations, int* evaluations, int* bad_point, real* work, long work_len) {
  long KFN = (long)K * NF * N, n = (long)K * NR, lw = acouman_amplitude_lm_work_size(K, N);
  real *rre, *rim, *fre, *fim, *c, *s;
  int kk, j, status, bad;
  *iterations = 0; *evaluations = 0; *bad_point = -1;
  if (work_len < acouman_amplitude_shape_work_size(K, N)) return ACOUMAN_BAD_WORKSPACE;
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
    if ((double)t[(long)kk * NT + 0] > am) { *bad_point = kk; return ACOUMAN_UNREACHABLE; }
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
