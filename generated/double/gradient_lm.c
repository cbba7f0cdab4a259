/* acouman generated code: Levenberg-Marquardt with the kernel trick for criterion `gradient`.
 * Do not edit; run `acouman codegen`. Problem hash ddaf72bf43a5005d1918e149d518171e743f4a2c72f8260df6197903f52b38cf. */
#define _GNU_SOURCE /* sincos */
#include <math.h>
#include <string.h>
#include "acouman_common.h"
#include "gradient.h"

#define NF 3
#define NT 2
#define NO 2
#define NR 3
#define FN acouman_gradient
#define SZ_ARG acouman_gradient_SZ_ARG
#define SZ_RES acouman_gradient_SZ_RES
#define SZ_IW acouman_gradient_SZ_IW
#define SZ_W acouman_gradient_SZ_W

#if 0
#define R_SINCOS sincosf
#define R_SQRT sqrtf
#define R_FABS fabsf
#else
#define R_SINCOS sincos
#define R_SQRT sqrt
#define R_FABS fabs
#endif

typedef acouman_real real;

/* One point: features z[2NF] (re..., im...), targets t[NT], options o[NO] ->
 * residuals r[NR] and the dense feature Jacobian jf[NR x 2NF], column-major. */
int acouman_gradient_point(const real* z, const real* t, const real* o, real k, real* r, real* jf) {
  const real* arg[SZ_ARG > 4 ? SZ_ARG : 4];
  real* res[SZ_RES > 2 ? SZ_RES : 2];
  casadi_int iw[SZ_IW + 1];
  real w[SZ_W + 1];
  arg[0] = z; arg[1] = t; arg[2] = o; arg[3] = &k;
  res[0] = r; res[1] = jf;
  return FN(arg, res, iw, w, 0);
}

long acouman_gradient_lm_work_size(int K, int N) {
  long n = (long)K * NR;
  return 2L * N + 4L * K * NF * N + 2 * n + 4L * K * NR * NF + n * N + 2 * n * n + n + 3L * N;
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
  for (j = 0; j < N; ++j) R_SINCOS(phi[j], s + j, c + j);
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
    acouman_gradient_point(z, t + (long)kk * NT, o, k, r + (long)kk * NR, jf + (long)kk * NR * 2 * NF);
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

int acouman_gradient_lm(int K, int N, const real* rre, const real* rim, const real* t, const real* o,
                      real k, const real* phi0, real* phi, real* r_out, int max_iter, real tol,
                      real mu0, real gtol, real xtol, int* iterations, int* evaluations,
                      real* work, long work_len) {
  long n = (long)K * NR;
  int status = ACOUMAN_MAX_ITERATIONS, it = 0, evals = 0;
  long KFN = (long)K * NF * N, KJ = (long)K * NR * 2 * NF;
  real *c, *s, *wre, *wim, *wre2, *wim2, *r, *r2, *jf, *jf2, *J, *G, *A, *y, *g, *step, *phi2, *tmp;
  real mu, nu = 2, cost, cost2;
  long i, j;
  if (work_len < acouman_gradient_lm_work_size(K, N)) return ACOUMAN_BAD_WORKSPACE;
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
