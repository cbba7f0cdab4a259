/* acouman generated code: a stand-alone driver for cross-checking builds (e.g. under
 * qemu-aarch64). Reads a problem from a binary file, runs one criterion's point function and
 * its LM solve, and prints every output with 17 significant digits. Do not edit. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "acouman_common.h"

typedef acouman_real real;
int acouman_amplitude_point(const real*, const real*, const real*, real, real*, real*);
long acouman_amplitude_lm_work_size(int, int);
int acouman_amplitude_lm(int, int, const real*, const real*, const real*, const real*, real, const real*,
                      real*, real*, int, real, real, real, real, int*, int*, real*, long);
long acouman_amplitude_shape_work_size(int, int);
int acouman_amplitude_shape(int, int, const double*, const double*, const int*, double, double, double,
                         const double*, const real*, const real*, const real*, int, real, real, real, real,
                         real*, int*, real*, real*, real*, int*, int*, int*, real*, long);
int acouman_gradient_point(const real*, const real*, const real*, real, real*, real*);
long acouman_gradient_lm_work_size(int, int);
int acouman_gradient_lm(int, int, const real*, const real*, const real*, const real*, real, const real*,
                      real*, real*, int, real, real, real, real, int*, int*, real*, long);
long acouman_gradient_shape_work_size(int, int);
int acouman_gradient_shape(int, int, const double*, const double*, const int*, double, double, double,
                         const double*, const real*, const real*, const real*, int, real, real, real, real,
                         real*, int*, real*, real*, real*, int*, int*, int*, real*, long);
int acouman_local_max_point(const real*, const real*, const real*, real, real*, real*);
long acouman_local_max_lm_work_size(int, int);
int acouman_local_max_lm(int, int, const real*, const real*, const real*, const real*, real, const real*,
                      real*, real*, int, real, real, real, real, int*, int*, real*, long);
long acouman_local_max_shape_work_size(int, int);
int acouman_local_max_shape(int, int, const double*, const double*, const int*, double, double, double,
                         const double*, const real*, const real*, const real*, int, real, real, real, real,
                         real*, int*, real*, real*, real*, int*, int*, int*, real*, long);
int acouman_true_max_point(const real*, const real*, const real*, real, real*, real*);
long acouman_true_max_lm_work_size(int, int);
int acouman_true_max_lm(int, int, const real*, const real*, const real*, const real*, real, const real*,
                      real*, real*, int, real, real, real, real, int*, int*, real*, long);
long acouman_true_max_shape_work_size(int, int);
int acouman_true_max_shape(int, int, const double*, const double*, const int*, double, double, double,
                         const double*, const real*, const real*, const real*, int, real, real, real, real,
                         real*, int*, real*, real*, real*, int*, int*, int*, real*, long);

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
  if (strcmp(name, "amplitude") == 0) {
    acouman_amplitude_point(z, zt, o, (real)k, pr, pj);
    for (i = 0; i < NR; ++i) printf("point_r %.17g\n", (double)pr[i]);
    for (i = 0; i < NR * 2 * NF; ++i) printf("point_j %.17g\n", (double)pj[i]);
    wl = acouman_amplitude_lm_work_size(K, N);
    work = (real*)malloc(sizeof(real) * wl);
    status = acouman_amplitude_lm(K, N, rre, rim, t, o, (real)k, phi0, phi, r, max_iter, (real)tol,
                               0, (real)1e-12, (real)1e-10, &it, &ev, work, wl);
    printf("status %d\niterations %d\nevaluations %d\n", status, it, ev);
    for (i = 0; i < K * NR; ++i) printf("lm_r %.17g\n", (double)r[i]);
    for (i = 0; i < N; ++i) printf("lm_phi %.17g\n", (double)phi[i]);
    if (N <= 1024) {
      int *deg = (int*)malloc(sizeof(int) * N), bad = -1;
      real *ach = (real*)malloc(sizeof(real) * 3 * K), *reach = (real*)malloc(sizeof(real) * 2 * K);
      wl = acouman_amplitude_shape_work_size(K, N);
      work = (real*)realloc(work, sizeof(real) * wl);
      status = acouman_amplitude_shape(K, N, geo + 3L * K, geo + 3L * K + 3L * N, en, k, geo[3L * K + 7L * N],
                                    geo[3L * K + 7L * N + 1], geo, t, o, phi0, max_iter, (real)tol, 0,
                                    (real)1e-12, (real)1e-10, phi, deg, ach, reach, r, &it, &ev, &bad, work, wl);
      printf("shape_status %d\nshape_iterations %d\n", status, it);
      for (i = 0; i < N; ++i) printf("shape_phi %.17g\n", (double)phi[i]);
      for (i = 0; i < N; ++i) printf("shape_deg %d\n", deg[i]);
      for (i = 0; i < 3 * K; ++i) printf("shape_ach %.17g\n", (double)ach[i]);
    }
    return 0;
  }
  if (strcmp(name, "gradient") == 0) {
    acouman_gradient_point(z, zt, o, (real)k, pr, pj);
    for (i = 0; i < NR; ++i) printf("point_r %.17g\n", (double)pr[i]);
    for (i = 0; i < NR * 2 * NF; ++i) printf("point_j %.17g\n", (double)pj[i]);
    wl = acouman_gradient_lm_work_size(K, N);
    work = (real*)malloc(sizeof(real) * wl);
    status = acouman_gradient_lm(K, N, rre, rim, t, o, (real)k, phi0, phi, r, max_iter, (real)tol,
                               0, (real)1e-12, (real)1e-10, &it, &ev, work, wl);
    printf("status %d\niterations %d\nevaluations %d\n", status, it, ev);
    for (i = 0; i < K * NR; ++i) printf("lm_r %.17g\n", (double)r[i]);
    for (i = 0; i < N; ++i) printf("lm_phi %.17g\n", (double)phi[i]);
    if (N <= 1024) {
      int *deg = (int*)malloc(sizeof(int) * N), bad = -1;
      real *ach = (real*)malloc(sizeof(real) * 3 * K), *reach = (real*)malloc(sizeof(real) * 2 * K);
      wl = acouman_gradient_shape_work_size(K, N);
      work = (real*)realloc(work, sizeof(real) * wl);
      status = acouman_gradient_shape(K, N, geo + 3L * K, geo + 3L * K + 3L * N, en, k, geo[3L * K + 7L * N],
                                    geo[3L * K + 7L * N + 1], geo, t, o, phi0, max_iter, (real)tol, 0,
                                    (real)1e-12, (real)1e-10, phi, deg, ach, reach, r, &it, &ev, &bad, work, wl);
      printf("shape_status %d\nshape_iterations %d\n", status, it);
      for (i = 0; i < N; ++i) printf("shape_phi %.17g\n", (double)phi[i]);
      for (i = 0; i < N; ++i) printf("shape_deg %d\n", deg[i]);
      for (i = 0; i < 3 * K; ++i) printf("shape_ach %.17g\n", (double)ach[i]);
    }
    return 0;
  }
  if (strcmp(name, "local_max") == 0) {
    acouman_local_max_point(z, zt, o, (real)k, pr, pj);
    for (i = 0; i < NR; ++i) printf("point_r %.17g\n", (double)pr[i]);
    for (i = 0; i < NR * 2 * NF; ++i) printf("point_j %.17g\n", (double)pj[i]);
    wl = acouman_local_max_lm_work_size(K, N);
    work = (real*)malloc(sizeof(real) * wl);
    status = acouman_local_max_lm(K, N, rre, rim, t, o, (real)k, phi0, phi, r, max_iter, (real)tol,
                               0, (real)1e-12, (real)1e-10, &it, &ev, work, wl);
    printf("status %d\niterations %d\nevaluations %d\n", status, it, ev);
    for (i = 0; i < K * NR; ++i) printf("lm_r %.17g\n", (double)r[i]);
    for (i = 0; i < N; ++i) printf("lm_phi %.17g\n", (double)phi[i]);
    if (N <= 1024) {
      int *deg = (int*)malloc(sizeof(int) * N), bad = -1;
      real *ach = (real*)malloc(sizeof(real) * 3 * K), *reach = (real*)malloc(sizeof(real) * 2 * K);
      wl = acouman_local_max_shape_work_size(K, N);
      work = (real*)realloc(work, sizeof(real) * wl);
      status = acouman_local_max_shape(K, N, geo + 3L * K, geo + 3L * K + 3L * N, en, k, geo[3L * K + 7L * N],
                                    geo[3L * K + 7L * N + 1], geo, t, o, phi0, max_iter, (real)tol, 0,
                                    (real)1e-12, (real)1e-10, phi, deg, ach, reach, r, &it, &ev, &bad, work, wl);
      printf("shape_status %d\nshape_iterations %d\n", status, it);
      for (i = 0; i < N; ++i) printf("shape_phi %.17g\n", (double)phi[i]);
      for (i = 0; i < N; ++i) printf("shape_deg %d\n", deg[i]);
      for (i = 0; i < 3 * K; ++i) printf("shape_ach %.17g\n", (double)ach[i]);
    }
    return 0;
  }
  if (strcmp(name, "true_max") == 0) {
    acouman_true_max_point(z, zt, o, (real)k, pr, pj);
    for (i = 0; i < NR; ++i) printf("point_r %.17g\n", (double)pr[i]);
    for (i = 0; i < NR * 2 * NF; ++i) printf("point_j %.17g\n", (double)pj[i]);
    wl = acouman_true_max_lm_work_size(K, N);
    work = (real*)malloc(sizeof(real) * wl);
    status = acouman_true_max_lm(K, N, rre, rim, t, o, (real)k, phi0, phi, r, max_iter, (real)tol,
                               0, (real)1e-12, (real)1e-10, &it, &ev, work, wl);
    printf("status %d\niterations %d\nevaluations %d\n", status, it, ev);
    for (i = 0; i < K * NR; ++i) printf("lm_r %.17g\n", (double)r[i]);
    for (i = 0; i < N; ++i) printf("lm_phi %.17g\n", (double)phi[i]);
    if (N <= 1024) {
      int *deg = (int*)malloc(sizeof(int) * N), bad = -1;
      real *ach = (real*)malloc(sizeof(real) * 3 * K), *reach = (real*)malloc(sizeof(real) * 2 * K);
      wl = acouman_true_max_shape_work_size(K, N);
      work = (real*)realloc(work, sizeof(real) * wl);
      status = acouman_true_max_shape(K, N, geo + 3L * K, geo + 3L * K + 3L * N, en, k, geo[3L * K + 7L * N],
                                    geo[3L * K + 7L * N + 1], geo, t, o, phi0, max_iter, (real)tol, 0,
                                    (real)1e-12, (real)1e-10, phi, deg, ach, reach, r, &it, &ev, &bad, work, wl);
      printf("shape_status %d\nshape_iterations %d\n", status, it);
      for (i = 0; i < N; ++i) printf("shape_phi %.17g\n", (double)phi[i]);
      for (i = 0; i < N; ++i) printf("shape_deg %d\n", deg[i]);
      for (i = 0; i < 3 * K; ++i) printf("shape_ach %.17g\n", (double)ach[i]);
    }
    return 0;
  }

  fprintf(stderr, "unknown criterion %s\n", name);
  return 4;
}
