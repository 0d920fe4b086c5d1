"""IPOPT on NLP functions compiled to C, cached on disk (setting ``ocp.compile``; docs/performance.md).

CasADi evaluates SX functions in its virtual machine, a few nanoseconds per instruction. The IPC relaxation of
the ring's stage OCP (N = 60, C = 10) has about 86 000 instructions in its Hessian alone, and there the
evaluations are half of IPOPT's time. CasADi can write the NLP's functions (``nlp_f``, ``nlp_g``,
``nlp_grad_f``, ``nlp_jac_g``, ``nlp_hess_l``) as C (``generate_dependencies``) and IPOPT can run on the
shared library built from them. The arithmetic is the same, so the iterates are the same (the tests compare
them bit for bit).

Compiling is slow (gcc -O1 takes about 50 s on that relaxation's 5 MB of C), so each library is built once
per machine and kept in a cache folder under a key: the sha256 of the CasADi version, the compiler, the level,
the kind of Hessian the options ask for and the serialised NLP (cost and constraints as functions of the
decision vector and the parameters). A cache hit skips even CasADi's symbolic derivatives. Processes that need
the same library at the same time wait on one lock file while the first compiles it, and a library appears only
when complete (an atomic rename).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

LEVELS = ("off", "O0", "O1", "O2")


def cache_dir(folder: str | os.PathLike | None = None) -> Path:
    """The folder of compiled NLPs: ``folder`` when given and not '', else ``$OCP_SNAM_CACHE/nlp``, else
    ``~/.cache/ocp_snam/nlp``."""
    if folder:
        return Path(folder).expanduser()
    root = os.environ.get("OCP_SNAM_CACHE")
    return Path(root).expanduser() / "nlp" if root else Path.home() / ".cache" / "ocp_snam" / "nlp"


def compiler() -> list[str]:
    """The C compiler command: ``$CC`` split as a shell would, else ``gcc``; InputError when it is not found."""
    from ocp_snam.errors import InputError

    cmd = shlex.split(os.environ.get("CC", "")) or ["gcc"]
    if shutil.which(cmd[0]) is None:
        raise InputError("ocp.compile", f"no C compiler {cmd[0]!r} on PATH: install gcc, point $CC at one, or set "
                                        "ocp.compile=off")
    return cmd


def nlp_key(nlp: dict, options: dict, level: str, cc: list[str]) -> str:
    """sha256 (hex) naming the library of ``nlp`` (``x``, ``p``, ``f``, ``g`` SX expressions) for a solver with
    ``options`` at optimisation ``level`` with compiler ``cc``."""
    import casadi as ca

    oracle = ca.Function("nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]])
    h = hashlib.sha256()
    # the library holds the functions only: of the options, only the Hessian's kind decides which are written
    hess = options.get("ipopt.hessian_approximation", "exact")
    h.update(json.dumps([ca.__version__, cc, level, hess]).encode())
    h.update(oracle.serialize().encode())
    return h.hexdigest()


def compiled_library(nlp: dict, options: dict, level: str, folder: str | os.PathLike | None = None) -> Path:
    """The shared library of ``nlp``'s functions at ``level`` ('O0', 'O1' or 'O2'), compiled on a cache miss."""
    import casadi as ca

    from ocp_snam.errors import InputError
    from ocp_snam.io import exclusive_lock

    if level not in LEVELS[1:]:
        raise InputError("ocp.compile", f"{level!r} is not a compile level; expected one of {LEVELS}")
    cc = compiler()
    root = cache_dir(folder)
    key = nlp_key(nlp, options, level, cc)
    lib = root / f"{key[:32]}.so"
    if lib.exists():
        return lib
    with exclusive_lock(root / f"{key[:32]}.lock", field="ocp.compile_dir", wait=True):
        if lib.exists():                      # another process compiled it while this one waited
            return lib
        print(f"ocp_snam: compiling an NLP's functions at -{level} into {lib} (once per machine; about a minute for "
              "a stage OCP's IPC relaxation)", file=sys.stderr, flush=True)
        solver = ca.nlpsol("nlp", "ipopt", nlp, options)
        with tempfile.TemporaryDirectory(dir=root, prefix=".build-") as tmp:
            src, out = Path(tmp) / "nlp.c", Path(tmp) / "nlp.so"
            with contextlib.chdir(tmp):           # CasADi takes a bare file name: it names the C functions too
                solver.generate_dependencies(src.name)
            run = subprocess.run([*cc, "-fPIC", "-shared", f"-{level}", str(src), "-o", str(out), "-lm"],
                                 capture_output=True, text=True)
            if run.returncode != 0:
                raise RuntimeError(f"compiling the NLP failed ({' '.join(cc)} exit {run.returncode}): "
                                   f"{run.stderr.strip()[-2000:]}")
            os.replace(out, lib)
    return lib


def nlpsol(name: str, nlp: dict, options: dict, level: str | None = None,
           folder: str | os.PathLike | None = None):
    """``casadi.nlpsol(name, "ipopt", nlp, options)``, on compiled functions unless ``level`` is 'off' (None: the
    setting ``ocp.compile``'s default); ``folder``: the cache (None: ``ocp.compile_dir``'s default)."""
    import casadi as ca

    from ocp_snam.settings import OcpSettings

    defaults = OcpSettings()
    level = defaults.compile if level is None else level
    if level == "off":
        return ca.nlpsol(name, "ipopt", nlp, options)
    lib = compiled_library(nlp, options, level, defaults.compile_dir if folder is None else folder)
    return ca.nlpsol(name, "ipopt", str(lib), options)
