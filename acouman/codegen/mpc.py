"""The MPC problem for ``acouman codegen``: the condensed QP of one table-index sequence
(5.25-5.31) and its accelerated-gradient-projection solve (5.32-5.34), declared in CasADi
and generated as one C function ``acouman_mpc_cost(nu, x0, Xr, qr) -> (P, J)``; ``qr`` scales the
orientation weight Q_r of (5.38) at run time (1: the thesis's).

The step size is ``1/lambda_max`` of the Jacobi-scaled Hessian, found by 30 unrolled power
iterations (an upper bound within 1e-3 on these well-conditioned QPs); the 35 AGP iterations
are unrolled as in the numpy path.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
from pathlib import Path

import casadi as ca
import numpy as np

from ..problems.mpc import (
    DP_MAX,
    MPC_WEIGHTS,
    TRIANGLE_ROTATION,
    TRIANGLE_TRANSLATION,
    mpc_problem,
    prediction_matrices,
    problem_hash,
)
from .pipeline import TARGETS, CodegenError, _run, build_dir, default_out_dir, sources_dir

__all__ = ["mpc_function", "generated_problem", "generate_mpc", "build_mpc", "load_mpc", "CompiledMPC"]

WRAPPER = r"""
/* acouman generated code: a flat-array entry point for acouman_mpc_cost. Do not edit. */
#include "mpc_cost.h"
int acouman_mpc_eval(const casadi_real* nu, const casadi_real* x0, const casadi_real* xr,
                     const casadi_real* qr, casadi_real* p, casadi_real* j) {
  const casadi_real* arg[acouman_mpc_cost_SZ_ARG > 4 ? acouman_mpc_cost_SZ_ARG : 4];
  casadi_real* res[acouman_mpc_cost_SZ_RES > 2 ? acouman_mpc_cost_SZ_RES : 2];
  casadi_int iw[acouman_mpc_cost_SZ_IW + 1];
  casadi_real w[acouman_mpc_cost_SZ_W + 1];
  arg[0] = nu; arg[1] = x0; arg[2] = xr; arg[3] = qr; res[0] = p; res[1] = j;
  return acouman_mpc_cost(arg, res, iw, w, 0);
}
/* n sequences at once (one call per swarm iteration): nu holds n column-major (hc x 3)
   blocks, p n blocks of hc amplitudes, j n costs. */
int acouman_mpc_eval_batch(int n, const casadi_real* nu, const casadi_real* x0, const casadi_real* xr,
                           const casadi_real* qr, casadi_real* p, casadi_real* j) {
  const casadi_int* si = acouman_mpc_cost_sparsity_in(0);
  const casadi_int* so = acouman_mpc_cost_sparsity_out(0);
  const casadi_int snu = si[0] * si[1], sp = so[0] * so[1];
  for (int i = 0; i < n; ++i) {
    int r = acouman_mpc_eval(nu + i * snu, x0, xr, qr, p + i * sp, j + i);
    if (r) return r;
  }
  return 0;
}
"""


def generated_problem(agp_iterations: int = 35, power_iterations: int = 30) -> dict:
    """The MPC problem the generated cost is made for: the thesis's models and weights (5.36,
    5.38), the orientation weight's scale an input (:func:`acouman.problems.mpc.mpc_problem`)."""
    return mpc_problem(TRIANGLE_TRANSLATION, TRIANGLE_ROTATION, MPC_WEIGHTS, agp_iterations, power_iterations)


def mpc_function(agp_iterations: int = 35, power_iterations: int = 30) -> ca.Function:
    """``acouman_mpc_cost(nu[hc x 3], x0[6], Xr[hp x 6], qr) -> (P[hc], J)`` for the thesis's
    models and weights (5.36, 5.38), the orientation weight multiplied by ``qr``."""

    w = MPC_WEIGHTS
    hp, hc = w.hp, w.hc
    nu = ca.SX.sym("nu", hc, 3)
    x0 = ca.SX.sym("x0", 6)
    Xr = ca.SX.sym("Xr", hp, 6)
    qr = ca.SX.sym("qr")
    H = w.R * ca.SX.eye(hc)
    F = ca.SX.zeros(hc)
    subs = [(prediction_matrices(TRIANGLE_TRANSLATION, hp), w.Qt, 0), (prediction_matrices(TRIANGLE_TRANSLATION, hp),
            w.Qt, 1), (prediction_matrices(TRIANGLE_ROTATION, hp), qr * ca.DM(w.Qr), 2)]
    for (powers, AB), Q, s in subs:
        Cs = [[ca.SX.zeros(2) if i < j else ca.DM(AB[i - j]) * nu[j, s] for j in range(hc)] for i in range(hp)]
        xs = x0[2 * s:2 * s + 2]
        for i in range(hp):
            free = ca.mtimes(ca.DM(powers[i + 1]), xs) - Xr[i, 2 * s:2 * s + 2].T
            for j in range(hc):
                qc = ca.mtimes(Q if isinstance(Q, ca.SX) else ca.DM(Q), Cs[i][j])
                F[j] += ca.dot(free, qc)
                for k in range(hc):
                    H[k, j] += ca.dot(Cs[i][k], qc)
    d = 1.0 / ca.sqrt(ca.diag(H))
    Hs = H * ca.mtimes(d, d.T)
    Fs = F * d
    v = ca.DM.ones(hc) / np.sqrt(hc)
    for _ in range(power_iterations):
        v = ca.mtimes(Hs, v)
        v = v / ca.norm_2(v)
    lam = 1.0 / (1.001 * ca.dot(v, ca.mtimes(Hs, v)))
    lo, hi = ca.SX.zeros(hc), DP_MAX / d
    x = ca.SX.zeros(hc)
    prev = x
    for k in range(agp_iterations):
        beta = 0.0 if k == 0 else (k - 1) / (k + 2)
        s_ = x + beta * (x - prev)
        prev = x
        x = ca.fmin(ca.fmax(s_ - lam * (ca.mtimes(Hs, s_) + Fs), lo), hi)
    P = ca.fmin(ca.fmax(x * d, 0.0), DP_MAX)  # the scaling round-trip must not leave the box
    J = 0.5 * ca.dot(P, ca.mtimes(H, P)) + ca.dot(F, P)
    return ca.Function("acouman_mpc_cost", [nu, x0, Xr, qr], [P, J], ["nu", "x0", "Xr", "qr"], ["P", "J"])


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def generate_mpc(out: Path | None = None, precision: str = "double") -> dict:
    """Write ``mpc_cost.c/.h`` and ``mpc_manifest.json`` into ``out/<precision>/``; skip when unchanged."""
    out = Path(out or default_out_dir())
    src = sources_dir(out, precision)
    src.mkdir(parents=True, exist_ok=True)
    fn = mpc_function()
    h = _sha(json.dumps({"fn": fn.serialize(), "casadi": ca.__version__, "precision": precision,
                         "wrapper": WRAPPER}).encode())
    man_path = src / "mpc_manifest.json"
    files = ["mpc_cost.c", "mpc_cost.h"]
    if man_path.is_file():
        old = json.loads(man_path.read_text())
        if old.get("hash") == h and "problem_hash" in old and all((src / f).is_file() and _sha((src / f).read_bytes()) == old["files"].get(f)
                                        for f in files):
            return old
    cwd = os.getcwd()
    try:
        os.chdir(src)
        cg = ca.CodeGenerator("mpc_cost.c", {"with_header": True, "casadi_real": precision})
        cg.add(fn)
        cg.generate()
    finally:
        os.chdir(cwd)
    with open(src / "mpc_cost.c", "a") as fh:
        fh.write(WRAPPER)
    prob = generated_problem()
    man = {"problem": "mpc", "hash": h, "casadi_version": ca.__version__, "precision": precision,
           "mpc_problem": prob, "problem_hash": problem_hash(prob),
           "files": {f: _sha((src / f).read_bytes()) for f in files}}
    man_path.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man


def build_mpc(out: Path | None = None, precision: str = "double", target: str = "native") -> Path:
    """Compile ``mpc_cost.c`` into ``build/<target>-<precision>/libacouman_mpc-<hash>.so``."""
    out = Path(out or default_out_dir())
    man = generate_mpc(out, precision)
    spec = TARGETS[target]
    cc = shutil.which(spec.compiler)
    if cc is None:
        raise CodegenError(f"C compiler {spec.compiler!r} for target {target} not found")
    bdir = build_dir(out, precision, target)
    bdir.mkdir(parents=True, exist_ok=True)
    lib = bdir / f"libacouman_mpc-{man['hash'][:12]}.so"
    if not lib.is_file():
        for old in bdir.glob("libacouman_mpc-*.so"):
            old.unlink()
        src = sources_dir(out, precision)
        _run([cc, *spec.flags, "-shared", "-I", str(src), str(src / "mpc_cost.c"), "-o", str(lib), "-lm"],
             "MPC library")
    return lib


class CompiledMPC:
    """ctypes access to ``acouman_mpc_eval``."""

    def __init__(self, lib: Path) -> None:
        self.lib = ctypes.CDLL(str(lib))
        f = self.lib.acouman_mpc_eval
        p = ctypes.c_void_p
        f.argtypes = [p, p, p, p, p, p]
        f.restype = ctypes.c_int
        self._f = f
        fb = self.lib.acouman_mpc_eval_batch
        fb.argtypes = [ctypes.c_int, p, p, p, p, p, p]
        fb.restype = ctypes.c_int
        self._fb = fb
        self._P = np.zeros(5)
        self._J = np.zeros(1)

    def prepare(self, x0: np.ndarray, Xr: np.ndarray, qr: float = 1.0) -> None:
        """Fix the state, references and orientation-weight scale of this period (shared by
        every particle's QP)."""
        self._qr = np.array([float(qr)])
        self._pqr = self._qr.ctypes.data
        self._x0 = np.ascontiguousarray(x0, dtype=float)
        self._Xr = np.asfortranarray(Xr, dtype=float)  # CasADi reads matrices column-major
        self._px0, self._pXr = self._x0.ctypes.data, self._Xr.ctypes.data
        self._pP, self._pJ = self._P.ctypes.data, self._J.ctypes.data

    def cost(self, nu: np.ndarray, x0: np.ndarray | None = None, Xr: np.ndarray | None = None,
             qr: float = 1.0) -> tuple[np.ndarray, float]:
        """Amplitudes P (hc,) and cost J of the table sequence ``nu`` (hc, 3)."""
        if x0 is not None:
            self.prepare(x0, Xr, qr)
        nu_c = np.ascontiguousarray(np.asarray(nu, dtype=float).T)  # column-major nu
        self._f(nu_c.ctypes.data, self._px0, self._pXr, self._pqr, self._pP, self._pJ)
        return self._P.copy(), float(self._J[0])

    def cost_batch(self, nus: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Amplitudes (n, hc) and costs (n,) of ``n`` table sequences ``nus`` (n, hc, 3) at the
        prepared state, in one call."""
        nus = np.asarray(nus, dtype=float)
        n, hc = nus.shape[0], nus.shape[1]
        nu_c = np.ascontiguousarray(nus.transpose(0, 2, 1))  # each block column-major
        P = np.empty((n, hc))
        J = np.empty(n)
        r = self._fb(n, nu_c.ctypes.data, self._px0, self._pXr, self._pqr, P.ctypes.data, J.ctypes.data)
        if r:
            raise CodegenError(f"the compiled MPC returned {r}")
        return P, J


_LOADED: dict[str, CompiledMPC] = {}


def load_mpc(out: Path | None = None, precision: str = "double", target: str = "native",
             problem: dict | None = None) -> CompiledMPC:
    """The compiled MPC cost; a clear error when it has not been built, is stale, or (given
    ``problem``, an :func:`acouman.problems.mpc.mpc_problem`) was generated for another problem:
    the manifest's ``problem_hash`` must match."""
    out = Path(out or default_out_dir())
    src = sources_dir(out, precision)
    man_path = src / "mpc_manifest.json"
    if not man_path.is_file():
        raise CodegenError(f"no generated MPC in {src}; run `acouman codegen`")
    man = json.loads(man_path.read_text())
    if problem is not None and man.get("problem_hash") != problem_hash(problem):
        made = man.get("mpc_problem")
        raise CodegenError("the compiled MPC was generated for another problem "
                           f"({'models ' + json.dumps([made['translation'], made['rotation']]) if made else 'no description: run acouman codegen'}); "
                           "these models and weights run in numpy")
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
        _LOADED[key] = CompiledMPC(lib)
    return _LOADED[key]
