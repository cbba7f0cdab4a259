"""The code-generation pipeline: describe, validate, generate, build, load, compare.

``generated/<precision>/`` holds the C sources and ``manifest.json`` (committed);
``generated/build/<target>-<precision>/`` the shared library and ``build.json`` (never
committed). Each stage can be called on its own; :func:`codegen` runs them in order and skips
generation and compilation when the recorded hashes match.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Sequence

import casadi as ca

from ..errors import CodegenError
from ..problems import Criterion, criteria, get_criterion
from . import templates

__all__ = [
    "CodegenError",
    "Target",
    "Precision",
    "TARGETS",
    "default_out_dir",
    "describe",
    "validate",
    "generate",
    "build",
    "codegen",
    "sources_dir",
    "build_dir",
    "machine_key",
    "ensure_built",
]

log = logging.getLogger("acouman.codegen")

Target = Literal["native", "aarch64"]
Precision = Literal["double", "float"]


@dataclass(frozen=True)
class TargetSpec:
    compiler: str
    flags: tuple[str, ...]
    shared: bool = True


#: Compilers and flags per target. ``native`` is the machine running acouman (on a
#: Raspberry Pi itself that is the Pi); ``aarch64`` cross-compiles for a Raspberry Pi 4.
#: ``-std=c99`` keeps a * b + c unfused (the same bits on every machine); ``-fno-math-errno``
#: lets loops with ``sqrt`` vectorise (the results are the same: only errno is not set).
_COMMON_FLAGS = ("-O3", "-fPIC", "-std=c99", "-fno-math-errno")
TARGETS: dict[str, TargetSpec] = {
    "native": TargetSpec(os.environ.get("CC", "cc"), ("-march=native", *_COMMON_FLAGS)),
    "aarch64": TargetSpec("aarch64-linux-gnu-gcc", ("-mcpu=cortex-a72", *_COMMON_FLAGS)),
}


_REPO_GENERATED = Path(__file__).resolve().parents[2] / "generated"
_FALLBACK: list[Path] = []


def default_out_dir() -> Path:
    """``$ACOUMAN_GENERATED``, else the checkout's ``generated/``, else ``~/.cache/acouman/generated``."""
    env = os.environ.get("ACOUMAN_GENERATED")
    if env:
        return Path(env)
    if not _FALLBACK:  # decided once per process
        repo = _REPO_GENERATED
        usable = repo.is_dir() and os.access(repo, os.W_OK)
        _FALLBACK.append(repo if usable else Path.home() / ".cache" / "acouman" / "generated")
    return _FALLBACK[0]


#: Files of a generated folder besides the criteria's: declarations, the cross-check
#: driver, the simulated rig's field kernel and the controllers' pairwise geometry (the last
#: two compiled into the library).
COMMON_FILES = ("acouman_common.h", "driver.c", "plant.c", "planner.c")
#: The common files compiled into the library.
LIBRARY_FILES = ("plant.c", "planner.c")


def sources_dir(out: Path, precision: Precision) -> Path:
    return Path(out) / precision


_KEYS: dict[str, str] = {}


def machine_key(target: Target) -> str:
    """What a build depends on besides its sources: the CPU (``-march=native`` code must not
    move to another one), the compiler and its version, the flags, and CasADi's version.

    A build is cached per key (:func:`build_dir`), so machines that share a checkout (a
    network home, a laptop and the rig's Pi) keep their own builds side by side.
    """
    if target not in TARGETS:
        raise CodegenError(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    if target not in _KEYS:
        spec = TARGETS[target]
        cc = shutil.which(spec.compiler) or spec.compiler
        parts = [target, _machine() if target == "native" else target, cc, _compiler_version(cc),
                 " ".join(spec.flags), ca.__version__]
        _KEYS[target] = _sha("\n".join(parts))[:10]
    return _KEYS[target]


def build_dir(out: Path, precision: Precision, target: Target) -> Path:
    """``out/build/<target>-<precision>-<machine key>/``: the build of this machine."""
    return Path(out) / "build" / f"{target}-{precision}-{machine_key(target)}"


def ensure_built(out: Path | None = None, precision: Precision = "double", target: Target = "native") -> bool:
    """Build the generated sources for this machine if they are not built yet (the first
    command that needs them on a fresh machine) or were built from other sources (the
    checkout was updated since), with a one-line note; True if it built.

    Set ``ACOUMAN_NO_AUTOBUILD=1`` to refuse instead (then :func:`acouman.codegen.load`
    raises and says to run ``acouman codegen``).
    """
    out = Path(out or default_out_dir())
    manifest = read_manifest(out, precision)
    if not manifest.get("problems") or os.environ.get("ACOUMAN_NO_AUTOBUILD"):
        return False
    bdir = build_dir(out, precision, target)
    rec = bdir / "build.json"
    why = "first use"
    if rec.is_file():
        why = "the generated sources changed since its last build"
        try:
            if json.loads(rec.read_text()).get("sources_hash") == _sources_hash(manifest, manifest["problems"]):
                return False
        except json.JSONDecodeError:
            why = "its build record is unreadable"
    import fcntl
    import time

    bdir.mkdir(parents=True, exist_ok=True)
    with open(bdir / ".lock", "w") as lock:  # two processes starting at once build once
        fcntl.flock(lock, fcntl.LOCK_EX)
        t0 = time.perf_counter()
        log.warning("acouman: compiling the generated kernels for this machine (%s) into %s", why, bdir)
        before = rec.read_text() if rec.is_file() else None
        record = build(out, precision, target)
        if before is None or json.loads(before).get("sources_hash") != record["sources_hash"]:
            log.warning("acouman: built %s in %.0f s (cached for this machine)", record["library"],
                        time.perf_counter() - t0)
    return True


def _sha(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


# ------------------------------------------------------------------------------------ describe
def describe(c: Criterion, precision: Precision = "double") -> dict[str, Any]:
    """Stage 1: what will be generated for ``c``, with the hash that decides regeneration."""
    fn = c.point_function()
    d = c.describe()
    d.update({
        "function": fn.name(),
        "n_features": c.n_features,
        "n_targets": c.n_targets,
        "n_options": len(c.options),
        "n_residuals": c.n_residuals,
        "precision": precision,
        "template_version": templates.TEMPLATE_VERSION,
        "casadi_version": ca.__version__,
    })
    # the template's text is part of the hash: an edited template regenerates every problem
    d["hash"] = _sha(json.dumps({"fn": fn.serialize(), "precision": precision,
                                 "template": templates.TEMPLATE_VERSION,
                                 "template_sha": _sha(templates.LM_C + templates.SINCOS_C
                                                      + templates.CHECK_AMPLITUDE + templates.CHECK_GRADIENT),
                                 "casadi": ca.__version__}, sort_keys=True))
    return d


# ------------------------------------------------------------------------------------ validate
def validate(c: Criterion) -> None:
    """Stage 2: the point function has the four inputs and two outputs of consistent sizes."""
    fn = c.point_function()
    nf2, nt, no = 2 * c.n_features, c.n_targets, len(c.options)
    problems = []
    if fn.n_in() != 4 or fn.n_out() != 2:
        problems.append(f"expected 4 inputs and 2 outputs, got {fn.n_in()} and {fn.n_out()}")
    else:
        want_in = [(nf2, 1), (nt, 1), (no, 1), (1, 1)]
        for i, want in enumerate(want_in):
            got = (fn.size1_in(i), fn.size2_in(i))
            if got != want and not (want[0] == 0 and got[0] == 0):
                problems.append(f"input {fn.name_in(i)} is {got[0]}x{got[1]}, expected {want[0]}x{want[1]}")
        nr = fn.size1_out(0)
        if fn.size2_out(0) != 1 or nr < 1:
            problems.append(f"residual is {fn.size1_out(0)}x{fn.size2_out(0)}, expected a column")
        if (fn.size1_out(1), fn.size2_out(1)) != (nr, nf2) or not fn.sparsity_out(1).is_dense():
            problems.append(f"jacobian must be dense {nr}x{nf2}")
    if not fn.is_a("SXFunction"):
        problems.append("the point function must be an SX function")
    if problems:
        raise CodegenError(f"criterion {c.name!r} cannot be generated: " + "; ".join(problems))


# ------------------------------------------------------------------------------------ generate
def _shape_values(c: Criterion) -> dict[str, str]:
    """The end-to-end shaping call's constants for ``c``: its feature indices, the derivative
    order its propagators need (at least 1: the reach check takes dP/dx, dP/dy), and the
    reachability checks of its target columns."""
    from ..field import _FEATURE_ORDER, FEATURES

    kinds = [t.kind for t in c.targets]
    checks = [templates.render(templates.CHECK_AMPLITUDE, COL=i) for i, kd in enumerate(kinds) if kd == "amplitude"]
    if "gradient_x" in kinds and "gradient_y" in kinds:
        checks.append(templates.render(templates.CHECK_GRADIENT, GX=kinds.index("gradient_x"),
                                       GY=kinds.index("gradient_y")))
    return {
        "FEAT": ", ".join(str(FEATURES.index(f)) for f in c.features),
        "NEED": "\n".join(f"#define NEED_{i} {int(f in c.features)}" for i, f in enumerate(FEATURES[4:])),
        "ORDER": str(max(1, max(_FEATURE_ORDER[f] for f in c.features))),
        "CHECKS": "\n".join(checks),
    }


def _manifest_path(out: Path, precision: Precision) -> Path:
    return sources_dir(out, precision) / "manifest.json"


def read_manifest(out: Path, precision: Precision) -> dict[str, Any]:
    p = _manifest_path(out, precision)
    if not p.is_file():
        return {}
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise CodegenError(f"{p} is not valid JSON ({exc}); delete it and rerun acouman codegen") from exc


def _files_for(name: str) -> list[str]:
    return [f"{name}.c", f"{name}.h", f"{name}_lm.c"]


def generate(
    names: Sequence[str] | None = None,
    out: Path | None = None,
    precision: Precision = "double",
    force: bool = False,
) -> dict[str, Any]:
    """Stage 3: write C for each criterion into ``out/<precision>/``; skip unchanged ones.

    Returns the manifest written: CasADi version, options, compile settings per target and,
    per problem, its description, hash and files with their SHA-256.
    """
    out = Path(out or default_out_dir())
    src = sources_dir(out, precision)
    src.mkdir(parents=True, exist_ok=True)
    names = list(names) if names is not None else sorted(criteria())
    old = read_manifest(out, precision)
    old_problems = old.get("problems", {})
    problems: dict[str, Any] = {}
    real = "float" if precision == "float" else "double"
    common = templates.render(templates.COMMON_H, REAL=real)
    (src / "acouman_common.h").write_text(common)
    for name in names:
        c = get_criterion(name)
        validate(c)
        desc = describe(c, precision)
        prev = old_problems.get(name)
        files = _files_for(name)
        if (not force and prev and prev.get("hash") == desc["hash"]
                and all((src / f).is_file() and _sha((src / f).read_bytes()) == prev["files"].get(f)
                        for f in files)):
            log.info("codegen: %s unchanged (hash %s), not regenerated", name, desc["hash"][:12])
            problems[name] = prev
            continue
        fn = c.point_function()
        cwd = os.getcwd()
        try:
            os.chdir(src)
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": real})
            cg.add(fn)
            cg.generate()
        finally:
            os.chdir(cwd)
        lm = templates.render(
            templates.LM_C, SINCOS=templates.SINCOS_C, NAME=name, NF=c.n_features, NT=max(c.n_targets, 0), NO=len(c.options),
            NR=c.n_residuals, FLOAT=int(precision == "float"), HASH=desc["hash"], **_shape_values(c),
        )
        (src / f"{name}_lm.c").write_text(lm)
        problems[name] = {
            "hash": desc["hash"],
            "description": desc,
            "files": {f: _sha((src / f).read_bytes()) for f in files},
        }
        log.info("codegen: generated %s (hash %s)", name, desc["hash"][:12])
    decls = "\n".join(templates.render(templates.DRIVER_DECL, NAME=n) for n in problems)
    cases = "".join(templates.render(templates.DRIVER_CASE, NAME=n) for n in problems)
    (src / "driver.c").write_text(templates.render(templates.DRIVER_C, DECLS=decls, DISPATCH=cases))
    (src / "plant.c").write_text(templates.render(templates.PLANT_C, SINCOS=templates.SINCOS_C))
    (src / "planner.c").write_text(templates.PLANNER_C)
    manifest = {
        "generator": "acouman codegen",
        "template_version": templates.TEMPLATE_VERSION,
        "casadi_version": ca.__version__,
        "precision": precision,
        "options": {"with_header": True, "casadi_real": real},
        "compile": {t: {"compiler": s.compiler, "flags": list(s.flags) + ["-shared", "-lm"]}
                    for t, s in TARGETS.items()},
        "common_files": {f: _sha((src / f).read_bytes()) for f in COMMON_FILES if (src / f).is_file()},
        "problems": problems,
    }
    _manifest_path(out, precision).write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return manifest


# --------------------------------------------------------------------------------------- build
def _machine() -> str:
    """The CPU the build is for (``-march=native`` code must not move to another CPU)."""
    import platform

    model = ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith(("model name", "cpu model", "hardware")):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{platform.machine()} {model}".strip()


def _compiler_version(cc: str) -> str:
    try:
        p = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30)
        return p.stdout.splitlines()[0] if p.returncode == 0 and p.stdout else "unknown"
    except (OSError, subprocess.TimeoutExpired):
        return "not found"


def _sources_hash(manifest: dict[str, Any], names: Iterable[str]) -> str:
    parts = [json.dumps(manifest.get("common_files", {}), sort_keys=True)]
    for n in sorted(names):
        parts.append(json.dumps(manifest["problems"][n]["files"], sort_keys=True))
    return _sha("\n".join(parts))


def build(
    out: Path | None = None,
    precision: Precision = "double",
    target: Target = "native",
    force: bool = False,
    driver: bool = False,
) -> dict[str, Any]:
    """Stage 4: compile the generated sources into ``libacouman-<hash>.so`` (and optionally the driver).

    Skips compilation when ``build.json`` records the same sources hash, compiler and flags.
    """
    out = Path(out or default_out_dir())
    if target not in TARGETS:
        raise CodegenError(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    manifest = read_manifest(out, precision)
    if not manifest.get("problems"):
        raise CodegenError(f"no generated sources in {sources_dir(out, precision)}; run acouman codegen")
    spec = TARGETS[target]
    cc = shutil.which(spec.compiler)
    if cc is None:
        hint = " (Debian: apt-get install gcc-aarch64-linux-gnu)" if target == "aarch64" else ""
        raise CodegenError(f"C compiler {spec.compiler!r} for target {target} not found{hint}")
    src = sources_dir(out, precision)
    bdir = build_dir(out, precision, target)
    bdir.mkdir(parents=True, exist_ok=True)
    names = sorted(manifest["problems"])
    shash = _sources_hash(manifest, names)
    # The library's name carries the sources hash: a rebuilt library gets a new path, so a
    # process that loaded the old one (dlopen caches by path) loads the new code.
    lib = bdir / f"libacouman-{shash[:12]}.so"
    drv = bdir / "driver"
    record_path = bdir / "build.json"
    flags = list(spec.flags)
    record = {"target": target, "precision": precision, "compiler": cc,
              "compiler_version": _compiler_version(cc), "flags": flags, "sources_hash": shash,
              "machine": _machine() if target == "native" else target,
              "problems": {n: manifest["problems"][n]["hash"] for n in names}, "library": lib.name}
    if record_path.is_file() and not force:
        try:
            old = json.loads(record_path.read_text())
        except json.JSONDecodeError:
            old = {}
        keys = ("sources_hash", "compiler", "flags", "compiler_version", "machine")
        same = {k: old.get(k) for k in keys} == {k: record[k] for k in keys}
        if same and lib.is_file() and (not driver or drv.is_file()):
            log.info("codegen: build %s up to date, not recompiled", bdir)
            return old
    for stale_lib in bdir.glob("libacouman-*.so"):  # the kernels' own: the MPC's library stays
        stale_lib.unlink()
    c_files = [str(src / f) for n in names for f in (f"{n}.c", f"{n}_lm.c")]
    extra = [str(src / f) for f in LIBRARY_FILES if f in manifest.get("common_files", {})]
    cmd = [cc, *flags, "-shared", "-I", str(src), *c_files, *extra, "-o", str(lib), "-lm"]
    _run(cmd, "library")
    if driver:
        dcmd = [cc, *[f for f in flags if f != "-fPIC"], "-I", str(src), str(src / "driver.c"),
                *c_files, "-o", str(drv), "-lm"]
        if target != "native":
            dcmd.insert(1, "-static")
        _run(dcmd, "driver")
        record["driver"] = drv.name
    record["command"] = cmd
    record_path.write_text(json.dumps(record, indent=1) + "\n")
    return record


def _run(cmd: list[str], what: str) -> None:
    log.info("codegen: %s", " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        first = (p.stderr or p.stdout).strip().splitlines()
        msg = next((l for l in first if "error" in l), first[0] if first else "no output")
        raise CodegenError(f"compiling the {what} failed: {msg}")


# ------------------------------------------------------------------------------------- codegen
@dataclass
class CodegenReport:
    """What one :func:`codegen` run did."""

    out: Path
    precision: str
    target: str
    generated: list[str] = field(default_factory=list)
    unchanged: list[str] = field(default_factory=list)
    built: bool = False
    library: Path | None = None


def codegen(
    names: Sequence[str] | None = None,
    out: Path | None = None,
    precision: Precision = "double",
    target: Target = "native",
    force: bool = False,
    driver: bool = False,
) -> CodegenReport:
    """Run describe, validate, generate and build; return what was done."""
    out = Path(out or default_out_dir())
    before = read_manifest(out, precision).get("problems", {})
    manifest = generate(names, out, precision, force)
    rep = CodegenReport(out=out, precision=precision, target=target)
    for n, p in manifest["problems"].items():
        (rep.unchanged if before.get(n, {}).get("hash") == p["hash"] and not force else rep.generated).append(n)
    bdir = build_dir(out, precision, target)
    old = (bdir / "build.json").read_text() if (bdir / "build.json").is_file() else None
    record = build(out, precision, target, force, driver)
    rep.built = old is None or json.dumps(record, indent=1) + "\n" != old
    rep.library = bdir / record["library"]
    return rep
