"""The MPC step for ``acouman codegen``: one call makes one MPC step of a planar object
(thesis 5.2.2), the particle swarm over table-index sequences (5.35) with the condensed QP
(5.25-5.31) of every sequence it visits solved by accelerated gradient projection (5.32-5.34).

The generated C (``mpc_step.c``) is rendered from :data:`MPC_C` with the problem's structure
(:func:`acouman.problems.mpc.mpc_structure`: horizons, table size, swarm size and iterations,
solver iterations) as constants. Everything else is a run-time input, so identified models run
compiled without a rebuild:

- ``params`` (:func:`acouman.problems.mpc.mpc_parameters`): drag, gain and period of the
  translation and rotation subsystems (discretised inside by the exact zero-order hold of
  ``v' = -d v + g u, x' = v``), Q_t, Q_r, the factor on Q_r, and R;
- ``table`` (m x 3): the pseudo-forces and torques of the lookup table in the object's frame,
  turned to the world frame at the state's orientation inside;
- ``x0`` (6), ``xr`` (hp x 6): the state and the references;
- ``rand``: the swarm's uniform random numbers in [0, 1), drawn by the caller from its seeded
  generator in the order :func:`acouman.solvers.pso.pso_indices` draws them, so that the
  compiled step and the numpy path make the same choices for the same seed;
- ``warm`` (hc indices or NULL) and ``near`` (m indices or NULL: the allowed index nearest to
  each, when some table points may not be used).

The condensed Hessian is assembled from nu-independent blocks computed once per step:
``H[j,k] = R delta_jk + sum_s nu[j,s] nu[k,s] G_s[j,k]`` with
``G_s[j,k] = sum_i (A^(i-j) B)' Q_s A^(i-k) B`` and ``F[j] = sum_s nu[j,s] f_s[j]`` with
``f_s[j] = sum_i (A^(i+1) x0_s - xr_s,i)' Q_s A^(i-j) B`` -- the same sums as
:func:`acouman.problems.mpc.condensed_qp`, grouped differently. The AGP takes its step from 30
power iterations, as the numpy path's ``agp(..., step="power")``.

The PSO arithmetic is that of :func:`~acouman.solvers.pso.pso_indices`, operation for
operation, compiled without floating-point contraction (``-ffp-contract=off``).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np

from ..errors import CodegenError
from ..problems.mpc import MPC_PARAMETER_NAMES, MPC_WEIGHTS, mpc_structure, structure_hash
from .pipeline import TARGETS, _run, build_dir, default_out_dir, sources_dir

__all__ = ["MPC_TEMPLATE_VERSION", "MPC_C", "default_structure", "render_mpc", "generate_mpc", "build_mpc",
           "load_mpc", "CompiledMPC", "random_count", "write_mpc_driver_input", "parse_mpc_driver_output"]

#: Bump when :data:`MPC_C` changes in a way the hash of the rendered text would not show.
MPC_TEMPLATE_VERSION = 2

#: Flags added to the target's for the MPC: no fused multiply-adds, so that the swarm's
#: arithmetic is numpy's (and the same on every target).
MPC_FLAGS = ("-ffp-contract=off",)

MPC_C = r"""/* acouman generated code: one MPC step of a planar object (thesis 5.2.2). Do not edit.
   Rendered by acouman.codegen.mpc from MPC_C, template version @TEMPLATE_VERSION@.
   Structure hash @STRUCTURE_HASH@. */
#include <math.h>
#include <stddef.h>
#include <string.h>

typedef @REAL@ mpc_real;

#define HP @HP@
#define HC @HC@
#define NTAB @M@
#define NPART @PARTICLES@
#define NITER @ITERATIONS@
#define NAGP @AGP@
#define NPOW @POWER@
#define DPMAX @DPMAX@
#define W_START @W_START@
#define W_END @W_END@
#define NPARAM @NPARAM@
#define NRAND (2 * NPART * HC * NITER)

/* sizes, for the loader's check */
int acouman_mpc_sizes(int* out) {
  out[0] = HP; out[1] = HC; out[2] = NTAB; out[3] = NPART; out[4] = NITER; out[5] = NAGP; out[6] = NPOW;
  out[7] = NPARAM; out[8] = NRAND; out[9] = (int)sizeof(mpc_real);
  return 0;
}

/* numpy's float remainder: the sign of the divisor */
static double py_mod(double a, double b) {
  double r = fmod(a, b);
  if (r != 0.0) {
    if ((b < 0.0) != (r < 0.0)) r += b;
  } else {
    r = copysign(0.0, b);
  }
  return r;
}

typedef struct {
  mpc_real G[2][HC][HC]; /* nu-independent Hessian blocks: translation, rotation */
  mpc_real f[3][HC];     /* nu-independent gradient blocks: x, y, theta */
  mpc_real R;
} mpc_blocks;

/* the zero-order hold of v' = -d v + g u, x' = v over T, and the prediction matrices */
static void prediction(mpc_real d, mpc_real g, mpc_real T, mpc_real pw[HP + 1][2][2], mpc_real ab[HP][2]) {
  mpc_real om = -expm1(-d * T); /* 1 - exp(-d T) */
  mpc_real A[2][2] = {{1 - om, 0}, {om / d, 1}};
  mpc_real B[2] = {g * om / d, g * (T - om / d) / d};
  pw[0][0][0] = 1; pw[0][0][1] = 0; pw[0][1][0] = 0; pw[0][1][1] = 1;
  for (int k = 1; k <= HP; ++k)
    for (int a = 0; a < 2; ++a)
      for (int b = 0; b < 2; ++b)
        pw[k][a][b] = A[a][0] * pw[k - 1][0][b] + A[a][1] * pw[k - 1][1][b];
  for (int k = 0; k < HP; ++k)
    for (int a = 0; a < 2; ++a) ab[k][a] = pw[k][a][0] * B[0] + pw[k][a][1] * B[1];
}

static mpc_real quad(const mpc_real u[2], const mpc_real Q[2][2], const mpc_real v[2]) {
  return u[0] * (Q[0][0] * v[0] + Q[0][1] * v[1]) + u[1] * (Q[1][0] * v[0] + Q[1][1] * v[1]);
}

/* G_s and f_s of this step's models, weights, state and references */
static void blocks(const mpc_real* params, const mpc_real* x0, const mpc_real* xr, mpc_blocks* out) {
  mpc_real pw[HP + 1][2][2], ab[HP][2], Q[2][2];
  for (int sub = 0; sub < 2; ++sub) {
    prediction(params[3 * sub], params[3 * sub + 1], params[3 * sub + 2], pw, ab);
    for (int a = 0; a < 2; ++a)
      for (int b = 0; b < 2; ++b)
        Q[a][b] = sub == 0 ? params[6 + 2 * a + b] : params[14] * params[10 + 2 * a + b];
    for (int j = 0; j < HC; ++j)
      for (int k = 0; k < HC; ++k) {
        mpc_real acc = 0;
        for (int i = j > k ? j : k; i < HP; ++i) acc += quad(ab[i - j], Q, ab[i - k]);
        out->G[sub][j][k] = acc;
      }
    for (int s = sub == 0 ? 0 : 2; s < (sub == 0 ? 2 : 3); ++s) {
      mpc_real fr[HP][2];
      const mpc_real* xs = x0 + 2 * s;
      for (int i = 0; i < HP; ++i)
        for (int a = 0; a < 2; ++a)
          fr[i][a] = pw[i + 1][a][0] * xs[0] + pw[i + 1][a][1] * xs[1] - xr[6 * i + 2 * s + a];
      for (int j = 0; j < HC; ++j) {
        mpc_real acc = 0;
        for (int i = j; i < HP; ++i) acc += quad(fr[i], Q, ab[i - j]);
        out->f[s][j] = acc;
      }
    }
  }
  out->R = params[15];
}

/* the condensed QP of the table sequence nu (HC x 3, world frame) by AGP: amplitudes P, cost */
static mpc_real solve_qp(const mpc_blocks* bl, const mpc_real nu[HC][3], mpc_real P[HC]) {
  mpc_real H[HC][HC], F[HC], d[HC], Hs[HC][HC], Fs[HC], hi[HC];
  for (int j = 0; j < HC; ++j) {
    F[j] = nu[j][0] * bl->f[0][j] + nu[j][1] * bl->f[1][j] + nu[j][2] * bl->f[2][j];
    for (int k = 0; k < HC; ++k)
      H[j][k] = (j == k ? bl->R : 0) + nu[j][0] * nu[k][0] * bl->G[0][j][k]
                + nu[j][1] * nu[k][1] * bl->G[0][j][k] + nu[j][2] * nu[k][2] * bl->G[1][j][k];
  }
  for (int j = 0; j < HC; ++j) d[j] = 1 / sqrt(H[j][j] > 1e-300 ? H[j][j] : 1e-300);
  for (int j = 0; j < HC; ++j) {
    Fs[j] = F[j] * d[j];
    hi[j] = DPMAX / d[j];
    for (int k = 0; k < HC; ++k) Hs[j][k] = H[j][k] * d[j] * d[k];
  }
  /* step 1 / (1.001 lambda_max) by power iteration from a uniform start */
  mpc_real v[HC], w[HC];
  for (int j = 0; j < HC; ++j) v[j] = 1 / sqrt((mpc_real)HC);
  for (int it = 0; it < NPOW; ++it) {
    mpc_real n2 = 0;
    for (int j = 0; j < HC; ++j) {
      mpc_real acc = 0;
      for (int k = 0; k < HC; ++k) acc += Hs[j][k] * v[k];
      w[j] = acc;
      n2 += acc * acc;
    }
    mpc_real n = sqrt(n2);
    for (int j = 0; j < HC; ++j) v[j] = w[j] / n;
  }
  mpc_real ray = 0;
  for (int j = 0; j < HC; ++j) {
    mpc_real acc = 0;
    for (int k = 0; k < HC; ++k) acc += Hs[j][k] * v[k];
    ray += v[j] * acc;
  }
  mpc_real lam = 1 / (1.001 * ray);
  mpc_real x[HC], prev[HC], s[HC];
  for (int j = 0; j < HC; ++j) x[j] = prev[j] = 0;
  for (int k = 0; k < NAGP; ++k) {
    mpc_real beta = k == 0 ? 0 : (mpc_real)(k - 1) / (mpc_real)(k + 2);
    for (int j = 0; j < HC; ++j) s[j] = x[j] + beta * (x[j] - prev[j]);
    for (int j = 0; j < HC; ++j) {
      mpc_real acc = 0;
      for (int i = 0; i < HC; ++i) acc += Hs[j][i] * s[i];
      mpc_real y = s[j] - lam * (acc + Fs[j]);
      prev[j] = x[j];
      x[j] = y < 0 ? 0 : (y > hi[j] ? hi[j] : y);
    }
  }
  mpc_real J = 0;
  for (int j = 0; j < HC; ++j) {
    mpc_real p = x[j] * d[j];
    P[j] = p < 0 ? 0 : (p > DPMAX ? DPMAX : p); /* the scaling round-trip must not leave the box */
  }
  for (int j = 0; j < HC; ++j) {
    mpc_real acc = 0;
    for (int k = 0; k < HC; ++k) acc += H[j][k] * P[k];
    J += 0.5 * P[j] * acc + F[j] * P[j];
  }
  return J;
}

/* one sequence's amplitudes and cost, for checking against the numpy QP */
int acouman_mpc_qp(const mpc_real* params, const mpc_real* nu, const mpc_real* x0, const mpc_real* xr,
                   mpc_real* P, mpc_real* J) {
  mpc_blocks bl;
  mpc_real n[HC][3];
  blocks(params, x0, xr, &bl);
  memcpy(n, nu, sizeof n);
  *J = solve_qp(&bl, (const mpc_real(*)[3])n, P);
  return 0;
}

typedef struct {
  const mpc_blocks* bl;
  const mpc_real* table;
  const int* near;
  mpc_real c, s;
} mpc_scorer;

static mpc_real score(const mpc_scorer* sc, const double z[HC], int idx[HC], mpc_real P[HC]) {
  mpc_real nu[HC][3];
  for (int j = 0; j < HC; ++j) {
    int i = (int)py_mod(rint(z[j]), (double)NTAB);
    if (sc->near) i = sc->near[i];
    idx[j] = i;
    const mpc_real* t = sc->table + 3 * i;
    nu[j][0] = t[0] * sc->c - t[1] * sc->s;
    nu[j][1] = t[0] * sc->s + t[1] * sc->c;
    nu[j][2] = t[2];
  }
  return solve_qp(sc->bl, (const mpc_real(*)[3])nu, P);
}

/* One MPC step: the swarm of pso_indices over table sequences, each scored by its QP.
   params (NPARAM), table (NTAB x 3, object frame, row-major), x0 (6: v_x, x, v_y, y, omega, theta),
   xr (HP x 6, row-major), near (NTAB or NULL), warm (HC or NULL), rand (NRAND uniforms in [0, 1)).
   Out: best (HC table indices), P (HC amplitudes above the dead zone), J (cost), evals (QPs). */
int acouman_mpc_step(const mpc_real* params, const mpc_real* table, const mpc_real* x0, const mpc_real* xr,
                     const int* near, const int* warm, const double* rand, int* best, mpc_real* P,
                     mpc_real* J, int* evals) {
  mpc_blocks bl;
  blocks(params, x0, xr, &bl);
  mpc_scorer sc = {&bl, table, near, cos(x0[5]), sin(x0[5])};
  const double m = (double)NTAB;
  double z[NPART][HC], v[NPART][HC], bz[NPART][HC], bc[NPART], gz[HC], gc;
  mpc_real bp[NPART][HC], gp[HC], p[HC];
  int idx[HC];
  const double* u = rand;
  for (int i = 0; i < NPART; ++i)
    for (int j = 0; j < HC; ++j) z[i][j] = 0.0 + (m - 0.0) * *u++;
  if (warm)
    for (int j = 0; j < HC; ++j) z[0][j] = (double)warm[j];
  const double vlo = -m / 4, vhi = m / 4;
  for (int i = 0; i < NPART; ++i)
    for (int j = 0; j < HC; ++j) v[i][j] = vlo + (vhi - vlo) * *u++;
  int g = 0;
  for (int i = 0; i < NPART; ++i) {
    bc[i] = score(&sc, z[i], idx, p);
    memcpy(bz[i], z[i], sizeof z[i]);
    memcpy(bp[i], p, sizeof p);
    if (bc[i] < bc[g]) g = i;
  }
  memcpy(gz, bz[g], sizeof gz);
  memcpy(gp, bp[g], sizeof gp);
  gc = bc[g];
  int n_evals = NPART;
  const int span = NITER - 2 > 1 ? NITER - 2 : 1;
  for (int it = 1; it < NITER; ++it) {
    const double wk = W_START + (W_END - W_START) * (double)(it - 1) / (double)span;
    const double* r1 = u;
    const double* r2 = u + NPART * HC;
    u += 2 * NPART * HC;
    for (int i = 0; i < NPART; ++i)
      for (int j = 0; j < HC; ++j) {
        const double a1 = 0.0 + (2.0 - 0.0) * r1[HC * i + j], a2 = 0.0 + (2.0 - 0.0) * r2[HC * i + j];
        const double db = py_mod(bz[i][j] - z[i][j] + m / 2, m) - m / 2;
        const double dg = py_mod(gz[j] - z[i][j] + m / 2, m) - m / 2;
        v[i][j] = wk * v[i][j] + a1 * db + a2 * dg;
        z[i][j] = py_mod(z[i][j] + v[i][j], m);
      }
    for (int i = 0; i < NPART; ++i) {
      double c = score(&sc, z[i], idx, p);
      if (c < bc[i]) {
        bc[i] = c;
        memcpy(bz[i], z[i], sizeof z[i]);
        memcpy(bp[i], p, sizeof p);
      }
    }
    n_evals += NPART;
    g = 0;
    for (int i = 1; i < NPART; ++i)
      if (bc[i] < bc[g]) g = i;
    if (bc[g] < gc) {
      gc = bc[g];
      memcpy(gz, bz[g], sizeof gz);
      memcpy(gp, bp[g], sizeof gp);
    }
  }
  for (int j = 0; j < HC; ++j) {
    int i = (int)py_mod(rint(gz[j]), m);
    best[j] = near ? near[i] : i;
    P[j] = gp[j];
  }
  *J = (mpc_real)gc;
  *evals = n_evals;
  return 0;
}

/* n objects' steps in one call: params (n x NPARAM), x0 (n x 6), xr (n x HP x 6), near (n x NTAB, or
   NULL; a row starting with -1 means every index is allowed), warm (n x HC or NULL; a row starting
   with -1: no warm start), rand (n x NRAND); the table is shared. */
int acouman_mpc_step_many(int n, const mpc_real* params, const mpc_real* table, const mpc_real* x0,
                          const mpc_real* xr, const int* near, const int* warm, const double* rand, int* best,
                          mpc_real* P, mpc_real* J, int* evals) {
  for (int o = 0; o < n; ++o) {
    const int* nr = near && near[NTAB * o] >= 0 ? near + NTAB * o : NULL;
    const int* wm = warm && warm[HC * o] >= 0 ? warm + HC * o : NULL;
    int r = acouman_mpc_step(params + NPARAM * o, table, x0 + 6 * o, xr + 6 * HP * o, nr, wm,
                             rand + NRAND * o, best + HC * o, P + HC * o, J + o, evals + o);
    if (r) return r;
  }
  return 0;
}
"""

MPC_DRIVER_C = r"""/* acouman generated code: a stand-alone MPC step for cross-checks. Do not edit.
   Input (little-endian doubles after a header of four int32: has_near, has_warm, count, 0):
   params (NPARAM), table (NTAB x 3), x0 (6), xr (HP x 6), rand (NRAND), near (NTAB, if has_near),
   warm (HC, if has_warm). Output: "best i", "P x", "J x", "evals n" lines, %.17g. */
#include <stdio.h>
#include <stdlib.h>
#include "mpc_step.c"

static int read_doubles(FILE* fh, double* out, int n) { return (int)fread(out, sizeof(double), n, fh) == n; }

int main(int argc, char** argv) {
  if (argc != 2) { fprintf(stderr, "usage: mpc_driver input.bin\n"); return 2; }
  FILE* fh = fopen(argv[1], "rb");
  if (!fh) { fprintf(stderr, "cannot open %s\n", argv[1]); return 2; }
  int head[4];
  if (fread(head, sizeof(int), 4, fh) != 4) { fprintf(stderr, "short header\n"); return 2; }
  static double params[NPARAM], table[NTAB * 3], x0[6], xr[HP * 6], rnd[NRAND], tmp[NTAB];
  static mpc_real rp[NPARAM], rt[NTAB * 3], rx[6], rxr[HP * 6], P[HC], J;
  int near[NTAB], warm[HC], best[HC], evals;
  if (!read_doubles(fh, params, NPARAM) || !read_doubles(fh, table, NTAB * 3) || !read_doubles(fh, x0, 6)
      || !read_doubles(fh, xr, HP * 6) || !read_doubles(fh, rnd, NRAND)) { fprintf(stderr, "short input\n"); return 2; }
  if (head[0]) { if (!read_doubles(fh, tmp, NTAB)) return 2; for (int i = 0; i < NTAB; ++i) near[i] = (int)tmp[i]; }
  if (head[1]) { if (!read_doubles(fh, tmp, HC)) return 2; for (int i = 0; i < HC; ++i) warm[i] = (int)tmp[i]; }
  fclose(fh);
  for (int i = 0; i < NPARAM; ++i) rp[i] = (mpc_real)params[i];
  for (int i = 0; i < NTAB * 3; ++i) rt[i] = (mpc_real)table[i];
  for (int i = 0; i < 6; ++i) rx[i] = (mpc_real)x0[i];
  for (int i = 0; i < HP * 6; ++i) rxr[i] = (mpc_real)xr[i];
  for (int rep = 0; rep < (head[2] > 0 ? head[2] : 1); ++rep) {
    int r = acouman_mpc_step(rp, rt, rx, rxr, head[0] ? near : NULL, head[1] ? warm : NULL, rnd, best, P, &J, &evals);
    if (r) { fprintf(stderr, "step returned %d\n", r); return 1; }
    for (int j = 0; j < HC; ++j) printf("best %d\n", best[j]);
    for (int j = 0; j < HC; ++j) printf("P %.17g\n", (double)P[j]);
    printf("J %.17g\nevals %d\n", (double)J, evals);
  }
  return 0;
}
"""


def default_structure() -> dict:
    """The structure ``acouman codegen`` builds: the thesis's horizons and weights' sizes (5.38),
    a 300-point table, 5 particles, 7 swarm iterations, 35 AGP and 30 power iterations -- the
    defaults of :class:`~acouman.control.planar.MPCPlanner`."""
    return mpc_structure(MPC_WEIGHTS, 300, 5, 7, 35, 30)


def random_count(structure: dict) -> int:
    """How many uniform random numbers one step consumes: z and v of every particle, then two
    per particle and index each further iteration (the draws of ``pso_indices``)."""
    return 2 * structure["particles"] * structure["hc"] * structure["iterations"]


def render_mpc(structure: dict, precision: str = "double") -> str:
    """The C source of the MPC step for ``structure`` (:func:`~acouman.problems.mpc.mpc_structure`)."""
    real = "float" if precision == "float" else "double"
    vals = {"TEMPLATE_VERSION": MPC_TEMPLATE_VERSION, "STRUCTURE_HASH": structure_hash(structure), "REAL": real,
            "HP": structure["hp"], "HC": structure["hc"], "M": structure["m"], "PARTICLES": structure["particles"],
            "ITERATIONS": structure["iterations"], "AGP": structure["agp_iterations"],
            "POWER": structure["power_iterations"], "DPMAX": repr(float(structure["dp_max"])),
            "W_START": repr(float(structure["w_start"])), "W_END": repr(float(structure["w_end"])),
            "NPARAM": len(MPC_PARAMETER_NAMES)}
    text = MPC_C
    for k, v in vals.items():
        text = text.replace(f"@{k}@", str(v))
    return text


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def _hash(structure: dict, precision: str) -> str:
    return _sha(json.dumps({"structure": structure, "precision": precision, "template": MPC_TEMPLATE_VERSION,
                            "c": MPC_C, "driver": MPC_DRIVER_C, "flags": MPC_FLAGS}, sort_keys=True).encode())


def generate_mpc(out: Path | None = None, precision: str = "double", structure: dict | None = None) -> dict:
    """Write ``mpc_step.c``, ``mpc_driver.c`` and ``mpc_manifest.json`` into ``out/<precision>/``;
    skip when unchanged. The manifest holds the structure and its hash."""
    out = Path(out or default_out_dir())
    structure = structure or default_structure()
    src = sources_dir(out, precision)
    src.mkdir(parents=True, exist_ok=True)
    h = _hash(structure, precision)
    man_path = src / "mpc_manifest.json"
    files = {"mpc_step.c": render_mpc(structure, precision), "mpc_driver.c": MPC_DRIVER_C}
    if man_path.is_file():
        try:
            old = json.loads(man_path.read_text())
        except json.JSONDecodeError:
            old = {}
        if old.get("hash") == h and all((src / f).is_file() and _sha((src / f).read_bytes()) == old["files"].get(f)
                                        for f in files):
            return old
    for stale in ("mpc_cost.c", "mpc_cost.h"):  # the sources of the fixed-model MPC this replaces
        (src / stale).unlink(missing_ok=True)
    for f, text in files.items():
        (src / f).write_text(text)
    man = {"problem": "mpc", "hash": h, "precision": precision, "template_version": MPC_TEMPLATE_VERSION,
           "structure": structure, "structure_hash": structure_hash(structure),
           "parameters": list(MPC_PARAMETER_NAMES), "random_count": random_count(structure),
           "files": {f: _sha((src / f).read_bytes()) for f in files}}
    man_path.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man


def build_mpc(out: Path | None = None, precision: str = "double", target: str = "native",
              driver: bool = False) -> Path:
    """Compile ``mpc_step.c`` into ``build/<target>-<precision>/libacouman_mpc-<hash>.so`` (and,
    with ``driver``, the stand-alone ``mpc_driver``, static for a cross target)."""
    out = Path(out or default_out_dir())
    man = generate_mpc(out, precision)
    if target not in TARGETS:
        raise CodegenError(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    spec = TARGETS[target]
    cc = shutil.which(spec.compiler)
    if cc is None:
        raise CodegenError(f"C compiler {spec.compiler!r} for target {target} not found")
    bdir = build_dir(out, precision, target)
    bdir.mkdir(parents=True, exist_ok=True)
    lib = bdir / f"libacouman_mpc-{man['hash'][:12]}.so"
    src = sources_dir(out, precision)
    flags = [*spec.flags, *MPC_FLAGS]
    if not lib.is_file():
        for old in bdir.glob("libacouman_mpc-*.so"):
            old.unlink()
        _run([cc, *flags, "-shared", "-I", str(src), str(src / "mpc_step.c"), "-o", str(lib), "-lm"], "MPC library")
    drv = bdir / "mpc_driver"
    stamp = bdir / "mpc_driver.hash"
    if driver and not (drv.is_file() and stamp.is_file() and stamp.read_text() == man["hash"]):
        cmd = [cc, *[f for f in flags if f != "-fPIC"], "-I", str(src), str(src / "mpc_driver.c"), "-o", str(drv),
               "-lm"]
        if target != "native":
            cmd.insert(1, "-static")
        _run(cmd, "MPC driver")
        stamp.write_text(man["hash"])
    return lib


_PTR = ctypes.c_void_p


class CompiledMPC:
    """ctypes access to ``acouman_mpc_step`` (one MPC step) and ``acouman_mpc_qp`` (one
    sequence's QP) of a build for one structure."""

    def __init__(self, lib: Path, manifest: dict) -> None:
        self.lib = ctypes.CDLL(str(lib))
        self.manifest = manifest
        self.structure = manifest["structure"]
        self.precision = manifest["precision"]
        self.dtype = np.float32 if self.precision == "float" else np.float64
        sizes = (ctypes.c_int * 10)()
        self.lib.acouman_mpc_sizes(sizes)
        st = self.structure
        want = [st["hp"], st["hc"], st["m"], st["particles"], st["iterations"], st["agp_iterations"],
                st["power_iterations"], len(MPC_PARAMETER_NAMES), random_count(st), np.dtype(self.dtype).itemsize]
        if list(sizes) != want:
            raise CodegenError(f"the MPC library {lib.name} does not match its manifest; run `acouman codegen`")
        self.hp, self.hc, self.m = st["hp"], st["hc"], st["m"]
        self.n_random = random_count(st)
        f = self.lib.acouman_mpc_step
        f.argtypes = [_PTR] * 11
        f.restype = ctypes.c_int
        fm = self.lib.acouman_mpc_step_many
        fm.argtypes = [ctypes.c_int] + [_PTR] * 11
        fm.restype = ctypes.c_int
        q = self.lib.acouman_mpc_qp
        q.argtypes = [_PTR] * 6
        q.restype = ctypes.c_int
        self._step, self._many, self._qp = f, fm, q
        self._best = np.zeros(self.hc, np.intc)
        self._P = np.zeros(self.hc, self.dtype)
        self._J = np.zeros(1, self.dtype)
        self._evals = np.zeros(1, np.intc)

    def _real(self, a: np.ndarray, shape: tuple[int, ...], what: str) -> np.ndarray:
        a = np.ascontiguousarray(a, self.dtype)
        if a.shape != shape:
            raise CodegenError(f"the compiled MPC step needs {what} of shape {shape}, got {a.shape}")
        return a

    def qp(self, params: np.ndarray, nu: np.ndarray, x0: np.ndarray, Xr: np.ndarray) -> tuple[np.ndarray, float]:
        """Amplitudes P (hc,) and cost J of the table sequence ``nu`` (hc, 3, world frame)."""
        p = self._real(params, (len(MPC_PARAMETER_NAMES),), "params")
        nu = self._real(nu, (self.hc, 3), "nu")
        x0 = self._real(x0, (6,), "x0")
        Xr = self._real(Xr, (self.hp, 6), "Xr")
        P, J = np.zeros(self.hc, self.dtype), np.zeros(1, self.dtype)
        self._qp(p.ctypes.data, nu.ctypes.data, x0.ctypes.data, Xr.ctypes.data, P.ctypes.data, J.ctypes.data)
        return P.astype(float), float(J[0])

    def step(self, params: np.ndarray, table: np.ndarray, x0: np.ndarray, Xr: np.ndarray, rand: np.ndarray,
             warm: np.ndarray | None = None, near: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray, float, int]:
        """One MPC step: (best table indices (hc,), their amplitudes above the dead zone (hc,),
        the cost, the number of QPs solved). ``table`` (m, 3) is in the object's frame, ``rand``
        the step's :func:`random_count` uniforms."""
        p = self._real(params, (len(MPC_PARAMETER_NAMES),), "params")
        tab = self._real(table, (self.m, 3), "a table")
        x0 = self._real(x0, (6,), "x0")
        Xr = self._real(Xr, (self.hp, 6), "Xr")
        u = np.ascontiguousarray(rand, np.float64)
        if u.shape != (self.n_random,):
            raise CodegenError(f"the compiled MPC step needs {self.n_random} random numbers, got {u.shape}")
        w = None if warm is None else np.ascontiguousarray(warm, np.intc)
        nr = None if near is None else np.ascontiguousarray(near, np.intc)
        r = self._step(p.ctypes.data, tab.ctypes.data, x0.ctypes.data, Xr.ctypes.data,
                       None if nr is None else nr.ctypes.data, None if w is None else w.ctypes.data, u.ctypes.data,
                       self._best.ctypes.data, self._P.ctypes.data, self._J.ctypes.data, self._evals.ctypes.data)
        if r:
            raise CodegenError(f"the compiled MPC step returned {r}")
        return self._best.astype(int), self._P.astype(float), float(self._J[0]), int(self._evals[0])

    def step_many(self, params: np.ndarray, table: np.ndarray, x0: np.ndarray, Xr: np.ndarray, rand: np.ndarray,
                  warm: np.ndarray, near: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step` for ``n`` objects in one call: params (n, NPARAM), x0 (n, 6), Xr (n, hp, 6),
        rand (n, random_count), warm (n, hc; a row starting with -1: none), near (n, m; a row
        starting with -1: every index allowed) or None. Returns best (n, hc), P (n, hc), J (n,),
        evals (n,)."""
        n = len(x0)
        p = self._real(params, (n, len(MPC_PARAMETER_NAMES)), "params")
        tab = self._real(table, (self.m, 3), "a table")
        x0 = self._real(x0, (n, 6), "x0")
        Xr = self._real(Xr, (n, self.hp, 6), "Xr")
        u = np.ascontiguousarray(rand, np.float64)
        if u.shape != (n, self.n_random):
            raise CodegenError(f"the compiled MPC step needs {self.n_random} random numbers per object")
        w = np.ascontiguousarray(warm, np.intc).reshape(n, self.hc)
        nr = None if near is None else np.ascontiguousarray(near, np.intc).reshape(n, self.m)
        best, P = np.zeros((n, self.hc), np.intc), np.zeros((n, self.hc), self.dtype)
        J, ev = np.zeros(n, self.dtype), np.zeros(n, np.intc)
        r = self._many(n, p.ctypes.data, tab.ctypes.data, x0.ctypes.data, Xr.ctypes.data,
                       None if nr is None else nr.ctypes.data, w.ctypes.data, u.ctypes.data, best.ctypes.data,
                       P.ctypes.data, J.ctypes.data, ev.ctypes.data)
        if r:
            raise CodegenError(f"the compiled MPC step returned {r}")
        return best.astype(int), P.astype(float), J.astype(float), ev.astype(int)


_LOADED: dict[str, CompiledMPC] = {}


def load_mpc(out: Path | None = None, precision: str = "double", target: str = "native",
             structure: dict | None = None) -> CompiledMPC:
    """The compiled MPC step; a clear error when it has not been built, or (given ``structure``,
    an :func:`acouman.problems.mpc.mpc_structure`) was generated for another structure: the
    manifest's ``structure_hash`` must match. Models, weights and table are run-time inputs and
    never a reason to refuse."""
    out = Path(out or default_out_dir())
    src = sources_dir(out, precision)
    man_path = src / "mpc_manifest.json"
    if (not man_path.is_file() and (src / "manifest.json").is_file()  # a checkout's generated/ without it
            and not os.environ.get("ACOUMAN_NO_AUTOBUILD")):
        # its sources are rendered from a template on each machine: generate and build on first use
        import logging

        logging.getLogger("acouman.codegen").warning(
            "acouman: generating and compiling the MPC for this machine (first use) into %s", out)
        build_mpc(out, precision, target)
    if not man_path.is_file():
        raise CodegenError(f"no generated MPC in {src}; run `acouman codegen`")
    try:
        man = json.loads(man_path.read_text())
    except json.JSONDecodeError as exc:
        raise CodegenError(f"{man_path} is not valid JSON ({exc}); rerun acouman codegen") from exc
    if "structure_hash" not in man:
        raise CodegenError("the compiled MPC is the fixed-model build of an older acouman; run `acouman codegen`")
    if structure is not None and man["structure_hash"] != structure_hash(structure):
        made = man["structure"]
        diff = ", ".join(f"{k} {structure.get(k)} (built: {made.get(k)})" for k in sorted(made)
                         if made.get(k) != structure.get(k))
        raise CodegenError(f"the compiled MPC was generated for another structure: {diff}; "
                           "run `acouman codegen` for it, or this MPC runs in numpy")
    lib = build_dir(out, precision, target) / f"libacouman_mpc-{man['hash'][:12]}.so"
    if not lib.is_file() and man.get("precision", precision) == precision and not os.environ.get("ACOUMAN_NO_AUTOBUILD"):
        import logging

        logging.getLogger("acouman.codegen").warning(
            "acouman: compiling the generated MPC for this machine (first use) into %s", lib.parent)
        lib = build_mpc(out, precision, target)
    if not lib.is_file():
        raise CodegenError(f"the MPC library {lib.name} is not built; run `acouman codegen`")
    key = str(lib)
    if key not in _LOADED:
        _LOADED[key] = CompiledMPC(lib, man)
    return _LOADED[key]


def write_mpc_driver_input(path: str | Path, params: np.ndarray, table: np.ndarray, x0: np.ndarray,
                           Xr: np.ndarray, rand: np.ndarray, near: np.ndarray | None = None,
                           warm: np.ndarray | None = None, repeats: int = 1) -> None:
    """The input file of the stand-alone ``mpc_driver`` (layout in ``mpc_driver.c``)."""
    head = struct.pack("<4i", int(near is not None), int(warm is not None), int(repeats), 0)
    parts = [np.asarray(params, float).ravel(), np.asarray(table, float).ravel(), np.asarray(x0, float).ravel(),
             np.asarray(Xr, float).ravel(), np.asarray(rand, float).ravel()]
    parts += [np.asarray(a, float).ravel() for a in (near, warm) if a is not None]
    Path(path).write_bytes(head + np.concatenate(parts).astype("<f8").tobytes())


def parse_mpc_driver_output(text: str) -> list[dict]:
    """The driver's steps: each {"best": (hc,) int, "P": (hc,), "J": float, "evals": int}."""
    steps: list[dict] = []
    cur: dict[str, list[float]] = {}
    for line in text.strip().splitlines():
        key, value = line.split()
        cur.setdefault(key, []).append(float(value))
        if key == "evals":
            steps.append({"best": np.array(cur["best"], int), "P": np.array(cur["P"]), "J": cur["J"][0],
                          "evals": int(cur["evals"][0])})
            cur = {}
    return steps
