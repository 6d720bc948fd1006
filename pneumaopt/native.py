"""Compiled CasADi functions: C code generation, an on-disk cache keyed by content, ctypes calls.

:func:`compile_functions` generates C for a group of CasADi functions, compiles it once with the
system C compiler into a shared library stored under the cache folder (``$PNEUMAOPT_CACHE``, else
``~/.cache/pneumaopt``) with the SHA-256 of the source, the compiler command and the CasADi version
in its name, and returns callables that invoke the compiled code directly through ctypes (a
microsecond per call instead of the ~100 µs of a CasADi call from Python).  Processes that need the
same library at once (test workers, process pools, command-line runs side by side) take a lock per
library in the cache folder, so one compiles and the others wait and load its result; within a
process, the same CasADi function objects are generated and loaded once.  Where no compiler
exists, or compilation fails, or ``PNEUMAOPT_NATIVE=0`` is set, the same callables evaluate the
CasADi functions in CasADi's virtual machine: slower, same algebra (results agree to rounding).

The compiler flags avoid ``-ffast-math`` and FMA contraction so that compiled and interpreted
results agree closely and runs are exactly repeatable on one machine.
"""
from __future__ import annotations

import ctypes
import hashlib
import threading
from collections import OrderedDict
from contextlib import contextmanager
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import casadi as ca
import numpy as np

from .errors import ModelError

CFLAGS = ("-O2", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")


#: the CPU features of x86-64-v3 (AVX2, BMI1/2, F16C, FMA, LZCNT = abm, MOVBE, XSAVE, and v2's), as /proc/cpuinfo names them
X86_64_V3 = frozenset("avx avx2 bmi1 bmi2 f16c fma abm movbe xsave cx16 lahf_lm popcnt sse4_1 sse4_2 ssse3".split())


@lru_cache(maxsize=None)
def isa_flags() -> tuple[str, ...]:
    """``("-march=x86-64-v3",)`` when this machine's CPU has every x86-64-v3 feature (Linux, from
    /proc/cpuinfo), else ``()``.  For the hot search only: the flags are part of the cache key, so a
    machine without the features never loads a library built with them; with ``-ffp-contract=off`` the
    FMA instructions are never used for ``a*b + c`` (no contraction), and the vector instructions compute
    the same IEEE operations (no reassociation without fast-math)."""
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return ()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ()
    for line in text.splitlines():
        if line.startswith("flags"):
            return ("-march=x86-64-v3",) if X86_64_V3 <= set(line.split(":", 1)[1].split()) else ()
    return ()


def cache_dir() -> Path:
    """The folder compiled libraries are kept in."""
    env = os.environ.get("PNEUMAOPT_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "pneumaopt"


def compiler() -> str | None:
    """The C compiler to use (``$CC``, else ``cc``/``gcc``), or ``None`` when there is none."""
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def native_enabled() -> bool:
    """False when ``PNEUMAOPT_NATIVE=0`` asks for the interpreted path."""
    return os.environ.get("PNEUMAOPT_NATIVE", "1") not in ("0", "false", "no")


class _Interpreted:
    """Calls a CasADi function in CasADi's VM with the :class:`_Compiled` calling convention."""

    compiled = False

    def __init__(self, fun: ca.Function):
        self.fun = fun
        self.name = fun.name()
        self.shapes_out = [(fun.size1_out(i), fun.size2_out(i)) for i in range(fun.n_out())]

        self.inputs = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self.outputs = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]

    def __call__(self, *args):
        out = self.fun.call([ca.DM(np.asarray(a, dtype=float)) for a in args])
        return [np.array(o.full()).reshape(s, order="F") if s[1] > 1 else np.array(o.full()).ravel()
                for o, s in zip(out, self.shapes_out)]

    def run(self) -> None:
        """Evaluate on the arrays in ``inputs`` (flat, column-major), writing ``outputs``."""
        shapes = [(self.fun.size1_in(i), self.fun.size2_in(i)) for i in range(self.fun.n_in())]
        out = self.fun.call([ca.DM(b.reshape(s, order="F")) for b, s in zip(self.inputs, shapes)])
        for buf, o in zip(self.outputs, out):
            buf[:] = np.asarray(o.full()).ravel(order="F")


class _Compiled:
    """Calls one function of a compiled CasADi library through ctypes with fixed work buffers.

    Inputs and outputs must be dense.  Arguments are numpy-convertible; matrices are read in
    CasADi's column-major order.  Outputs are returned as fresh numpy arrays (1-D for column
    vectors, 2-D for matrices).  Not thread-safe: one instance per thread.
    """

    compiled = True

    def __init__(self, lib: ctypes.CDLL, fun: ca.Function, name: str):
        self.name = name
        self._fn = getattr(lib, name)
        self._fn.restype = ctypes.c_int
        cint = ctypes.c_longlong  # generate_source() fixes casadi_int to long long int
        sz = [cint() for _ in range(4)]
        work = getattr(lib, f"{name}_work")
        work.restype = ctypes.c_int
        work(*[ctypes.byref(s) for s in sz])
        n_arg, n_res, n_iw, n_w = (int(s.value) for s in sz)
        for i in range(fun.n_in()):
            if not fun.sparsity_in(i).is_dense():
                raise ModelError(f"input {i} of {name} is sparse; only dense functions are compiled.")
        self._in = self.inputs = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        self._out = self.outputs = [np.zeros(fun.nnz_out(i)) for i in range(fun.n_out())]
        self.shapes_in = [(fun.size1_in(i), fun.size2_in(i)) for i in range(fun.n_in())]
        self.shapes_out = [(fun.size1_out(i), fun.size2_out(i)) for i in range(fun.n_out())]
        dp = ctypes.POINTER(ctypes.c_double)
        self._arg = (dp * max(n_arg, len(self._in)))(*[b.ctypes.data_as(dp) for b in self._in])
        self._res = (dp * max(n_res, len(self._out)))(*[b.ctypes.data_as(dp) for b in self._out])
        self._iw = (cint * max(n_iw, 1))()
        self._w = (ctypes.c_double * max(n_w, 1))()
        incref = getattr(lib, f"{name}_incref", None)
        if incref is not None:
            incref()
        checkout = getattr(lib, f"{name}_checkout", None)
        self._mem = ctypes.c_int(checkout() if checkout is not None else 0)
        self._lib = lib  # keep the library alive

    def __call__(self, *args):
        for buf, a, shape in zip(self._in, args, self.shapes_in):
            a = np.asarray(a, dtype=float)
            if a.size != buf.size:
                raise ModelError(f"{self.name}: argument of shape {a.shape} given where {shape} is expected.")
            buf[:] = a.ravel(order="F") if a.ndim == 2 else a.ravel()
        self.run()
        return [b.reshape(s, order="F").copy() if s[1] > 1 else b.copy()
                for b, s in zip(self._out, self.shapes_out)]

    def run(self) -> None:
        """Evaluate on the arrays in ``inputs`` (flat, column-major), writing ``outputs``: the
        allocation-free call for hot loops."""
        if self._fn(self._arg, self._res, self._iw, self._w, self._mem) != 0:
            raise FloatingPointError(f"compiled function {self.name} returned an error")


@contextmanager
def build_lock(path: Path):
    """An exclusive lock on ``path`` (created if missing) between processes and threads, held for the
    ``with`` block: ``fcntl.flock`` where it exists (POSIX), else no lock (concurrent builders then
    each compile, and the atomic rename still leaves one complete file)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _build(source: str, tag: str, cflags: Sequence[str] = CFLAGS, warn: bool = True) -> Path | None:
    """Compile ``source`` into the cache (named by the SHA-256 of the source, the compiler, ``cflags`` and
    the CasADi version) and return the library's path, or ``None`` (no compiler, or it failed: with a
    warning unless ``warn`` is false).  A builder holds the library's lock (``<name>.lock`` beside it)
    while it compiles; another process asking for the same library meanwhile waits and takes the file."""
    cc = compiler()
    if cc is None:
        return None
    key = hashlib.sha256("\n".join([source, cc, " ".join(cflags), ca.__version__]).encode()).hexdigest()[:24]
    folder = cache_dir()
    lib = folder / f"{tag}_{key}.so"
    if lib.exists():
        return lib
    folder.mkdir(parents=True, exist_ok=True)
    with build_lock(lib.with_suffix(".lock")):
        if lib.exists():  # built by the process we waited for
            return lib
        return _compile_into(source, tag, cc, cflags, lib, warn)


def _compile_into(source: str, tag: str, cc: str, cflags: Sequence[str], lib: Path, warn: bool) -> Path | None:
    with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
        c_file = Path(tmp) / f"{tag}.c"
        c_file.write_text(source)
        tmp_lib = Path(tmp) / f"{tag}.so"
        proc = subprocess.run([cc, *cflags, str(c_file), "-o", str(tmp_lib), "-lm"],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            if not warn:
                return None
            warnings.warn(f"C compilation of {tag} failed; using the interpreted path. "
                          f"Compiler said: {proc.stderr.strip()[:500]}", RuntimeWarning, stacklevel=4)
            return None
        os.replace(tmp_lib, lib)  # atomic: concurrent builders leave one complete file
    return lib


def generate_source(functions: Sequence[ca.Function], tag: str) -> str:
    """The C source CasADi generates for ``functions`` (deterministic for the same graphs)."""
    with tempfile.TemporaryDirectory() as tmp:
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False, "casadi_int": "long long int"})
            for f in functions:
                gen.add(f)
            gen.generate()
            return Path(f"{tag}.c").read_text()
        finally:
            os.chdir(cwd)


#: libraries loaded in this process, by the identity of the CasADi functions (kept alive in the entry, so
#: an id is never reused while its entry exists), the tag, the compiler and the cache folder: the same
#: function objects (the builders cache them) are generated, hashed and loaded once; most recent last
_LOADED: OrderedDict = OrderedDict()
_LOADED_MAX = 64
_LOADED_LOCK = threading.Lock()


def _load(functions: Sequence[ca.Function], tag: str) -> ctypes.CDLL | None:
    memo = (tuple(id(f) for f in functions), tag, compiler(), str(cache_dir()))
    with _LOADED_LOCK:
        hit = _LOADED.get(memo)
        if hit is not None:
            _LOADED.move_to_end(memo)
            return hit[1]
    path = _build(generate_source(functions, tag), tag)
    if path is None:
        return None
    lib = ctypes.CDLL(str(path))
    with _LOADED_LOCK:
        _LOADED[memo] = (tuple(functions), lib)
        while len(_LOADED) > _LOADED_MAX:
            _LOADED.popitem(last=False)
    return lib


def compile_functions(functions: Sequence[ca.Function], tag: str, *, native: bool | None = None):
    """Callables for ``functions`` (compiled where possible), in the same order.

    Each callable takes the inputs positionally as numpy-convertible arrays and returns the list of
    outputs as numpy arrays.  Its ``compiled`` attribute says which path it takes.  Every call returns
    new callables (their work buffers are their own), sharing the library loaded for the same functions.
    """
    use_native = native_enabled() if native is None else native
    if use_native:
        lib = _load(functions, tag)
        if lib is not None:
            return [_Compiled(lib, f, f.name()) for f in functions]
    return [_Interpreted(f) for f in functions]
