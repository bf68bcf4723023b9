"""Compiled evaluation of CasADi Functions, shared by the whole project.

A :class:`CompiledFunction` wraps a :class:`casadi.Function`.  When a C compiler is available the
function is generated as C by CasADi, compiled with the system compiler into a shared library that
is cached on disk, and called through :mod:`ctypes` with preallocated argument, result and work
arrays.  That call costs well under a microsecond of overhead, against about 15 us for a CasADi
Function called from Python, which is what makes a C/GMRES update of a few microseconds
possible.  Without a compiler the function is evaluated by CasADi's virtual machine instead, with
one :class:`RuntimeWarning` per process; both paths give the same numbers to rounding.

Conventions.  Every input and output is dense float64, flattened column-major like CasADi: an
``(n1, n2)`` argument is passed as a vector of ``n1 * n2`` numbers (a column vector ``(n, 1)`` is
simply its ``n`` entries).  Sparse inputs are filled from the dense vector (entries outside the
pattern are ignored); sparse outputs are densified (structural zeros come back as 0.0).

Environment.

``RIMLESS_NO_COMPILE=1``
    never compile, always use the virtual machine.
``CC``
    the C compiler command (default: the first of ``cc``, ``gcc`` on the PATH).
``RIMLESS_CACHE_DIR``
    where compiled libraries are kept (default ``~/.cache/rimless``).  A library's file name
    holds the sha256 of its C source and compiler command, so a stale one is never loaded.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import re
import shlex
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "CACHE_STATS",
    "CompiledFunction",
    "cache_dir",
    "compile_c",
    "compile_functions",
    "compile_library",
    "cpu_flags",
    "find_compiler",
]

#: Flags for every compilation.  No ``-march=native`` (a cache directory may be shared between
#: machines) and no ``-ffast-math`` (the compiled results must match the VM to 1e-12).
COMPILE_FLAGS: tuple[str, ...] = ("-O3", "-fPIC", "-shared")

def cpu_flags() -> tuple[str, ...]:
    """Extra compiler flags for code that must run fast and stay bit-identical to the portable
    build (the native walk and the NMPC sample the Python path calls).

    On an x86-64 CPU with AVX2 and FMA the code is compiled for them (VEX encoding avoids the
    SSE/AVX transition stalls around glibc's FMA variants of sin/cos: about 25% off a C/GMRES
    update) with ``-ffp-contract=off``, so that no multiply-add is fused and the results stay
    bit-identical to the portable build.  The flags are part of a library's cache key, so a
    machine without AVX2 never loads such a library.  ``-fno-semantic-interposition`` lets the
    compiler inline CasADi's small helpers (``casadi_sq``...) that ``-fPIC`` would otherwise
    call through the PLT.
    """
    flags = ["-fno-semantic-interposition"]
    if _cpu_has("avx2", "fma"):
        flags += ["-mavx2", "-mfma", "-ffp-contract=off"]
    return tuple(flags)


def _cpu_has(*features: str) -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return all(f in have for f in features)
    except OSError:
        pass
    return False


#: Counters for tests and diagnostics: libraries compiled and libraries found in the cache by this
#: process.
CACHE_STATS: dict[str, int] = {"compiled": 0, "cache_hits": 0}

_casadi_int = ctypes.c_longlong  # matches the "casadi_int" option passed to the generator
_CODEGEN_OPTIONS = {"with_header": False, "casadi_int": "long long int", "casadi_real": "double"}
_fallback_warned = False


def _warn_fallback(reason: str) -> None:
    global _fallback_warned
    if _fallback_warned:
        return
    _fallback_warned = True
    warnings.warn(f"rimless.codegen: {reason}; evaluating CasADi functions with the virtual "
                  f"machine (slower, same results)", RuntimeWarning, stacklevel=3)


def find_compiler() -> tuple[list[str] | None, str]:
    """Return ``(command, reason)``: the C compiler command to use, or ``None`` and why not.

    ``RIMLESS_NO_COMPILE=1`` disables compilation; ``$CC`` (which may hold arguments, e.g.
    ``"gcc -m64"``) is used when set, else ``cc`` or ``gcc`` from the PATH.
    """
    if os.environ.get("RIMLESS_NO_COMPILE", "").strip() not in ("", "0"):
        return None, "compilation disabled by RIMLESS_NO_COMPILE"
    cc_env = os.environ.get("CC", "").strip()
    if cc_env:
        cmd = shlex.split(cc_env)
        path = shutil.which(cmd[0])
        if path is None:
            return None, f"C compiler {cmd[0]!r} (from $CC) not found"
        return [path, *cmd[1:]], ""
    for name in ("cc", "gcc"):
        path = shutil.which(name)
        if path is not None:
            return [path], ""
    return None, "no C compiler found (tried 'cc' and 'gcc'; set $CC)"


def cache_dir() -> Path:
    """Directory of the compiled libraries (``$RIMLESS_CACHE_DIR`` or ``~/.cache/rimless``)."""
    env = os.environ.get("RIMLESS_CACHE_DIR", "").strip()
    return Path(env) if env else Path.home() / ".cache" / "rimless"


def _c_name(name: str) -> str:
    safe = re.sub(r"\W", "_", name)
    return safe if safe and not safe[0].isdigit() else f"f_{safe}"


def _dense_wrapper(fn: ca.Function, c_name: str) -> ca.Function:
    """``fn`` with dense inputs and outputs, renamed to a valid C identifier."""
    sym = ca.SX.sym if fn.is_a("SXFunction") else ca.MX.sym
    args = [sym(fn.name_in(i), *fn.size_in(i)) for i in range(fn.n_in())]
    outs = fn.call(args)
    return ca.Function(c_name, args, [ca.densify(o) for o in outs],
                       list(fn.name_in()), list(fn.name_out()))


def _build_library(wrappers: Sequence[ca.Function], compiler: list[str],
                   extra_source: str = "", extra_flags: Sequence[str] = ()) -> ctypes.CDLL:
    """Generate one C file for ``wrappers`` (plus ``extra_source`` appended), compile it (or
    reuse the cache) and load it."""
    gen = ca.CodeGenerator("rimless_lib", _CODEGEN_OPTIONS)
    for w in wrappers:
        gen.add(w)
    return _compile_source(gen.dump() + extra_source, wrappers[0].name(), compiler,
                           extra_flags)


def _compile_source(source: str, name: str, compiler: list[str],
                    extra_flags: Sequence[str] = ()) -> ctypes.CDLL:
    """Compile C ``source`` into a shared library cached by its hash (or reuse it); load it."""
    flags = [*COMPILE_FLAGS, *extra_flags]
    key = hashlib.sha256("\0".join([source, *compiler, *flags]).encode()).hexdigest()
    directory = cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / f"{name[:40]}_{key[:24]}.so"
    if target.exists():
        CACHE_STATS["cache_hits"] += 1
    else:
        # Compile into a private temporary file and rename it into place: os.replace is atomic,
        # so another process (a dask worker) loads either nothing or a complete library.
        with tempfile.TemporaryDirectory(dir=directory, prefix=".build-") as tmp:
            src = Path(tmp) / "src.c"
            src.write_text(source)
            out = Path(tmp) / "lib.so"
            proc = subprocess.run([*compiler, *flags, "-o", str(out), str(src), "-lm"],
                                  capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                raise RuntimeError(f"C compilation failed ({' '.join(compiler)}): "
                                   f"{proc.stderr.strip()[:2000]}")
            os.replace(out, target)
        CACHE_STATS["compiled"] += 1
    return ctypes.CDLL(str(target))


# One call through a zero-argument-like trampoline: ctypes converts one pointer instead of five
# arguments (about 0.15 us less per call, a tenth of a C/GMRES update).
_TRAMPOLINE = """
typedef int (*rl_fn)(const double **, double **, long long int *, double *, int);
typedef struct { rl_fn f; const double **arg; double **res; long long int *iw; double *w;
                 long long int mem; } rl_binding;
int rl_call(const rl_binding *b) { return b->f(b->arg, b->res, b->iw, b->w, (int)b->mem); }
"""


class _Binding(ctypes.Structure):
    _fields_ = [("f", ctypes.c_void_p), ("arg", ctypes.c_void_p), ("res", ctypes.c_void_p),
                ("iw", ctypes.c_void_p), ("w", ctypes.c_void_p), ("mem", ctypes.c_longlong)]


_TRAMPOLINE_LIB: list[Any] = []


def _trampoline() -> Any:
    """``rl_call`` of the trampoline library (compiled once, cached), or None."""
    if not _TRAMPOLINE_LIB:
        fn = None
        compiler, _ = find_compiler()
        if compiler is not None:
            try:
                fn = _compile_source(_TRAMPOLINE, "rimless_trampoline", compiler).rl_call
                fn.restype = ctypes.c_int
                fn.argtypes = None
            except (OSError, RuntimeError):
                fn = None
        _TRAMPOLINE_LIB.append(fn)
    return _TRAMPOLINE_LIB[0]


class CompiledFunction:
    """A CasADi Function evaluated by compiled C code (or by the CasADi VM as a fallback).

    Parameters
    ----------
    fn : casadi.Function
        The function; any sparsity, any number of inputs and outputs.
    compile : bool, default True
        Compile when a compiler exists.  ``False`` always uses the VM, without a warning.
    extra_flags : sequence of str
        Compiler flags after :data:`COMPILE_FLAGS` (e.g. :func:`cpu_flags`; part of the
        cache key).

    Attributes
    ----------
    compiled : bool
        True when calls run the compiled C code.
    inputs : list of numpy.ndarray
        Preallocated input buffers, one flat float64 vector of ``numel_in(i)`` entries each
        (column-major).  Write into them and call :meth:`eval` for the cheapest possible call.
    outputs : list of numpy.ndarray
        Output buffers, one flat float64 vector of ``numel_out(i)`` entries each, overwritten by
        every call.

    Notes
    -----
    An instance owns its buffers and is not thread-safe; give each thread its own instance
    (construction after the first is cheap: the library comes from the cache).  Instances pickle
    by CasADi's serialisation and recompile (or reload from the cache) on unpickling.
    """

    def __init__(self, fn: ca.Function, *, compile: bool = True,
                 extra_flags: Sequence[str] = (),
                 _library: ctypes.CDLL | None = None, _symbol: str | None = None,
                 _try_compile: bool = True) -> None:
        if not isinstance(fn, ca.Function):
            raise TypeError(f"fn: expected a casadi.Function, got {type(fn).__name__}")
        self.fn = fn
        self.name = fn.name()
        self._compile_requested = compile
        self._extra_flags = tuple(extra_flags)
        self._c_name = _symbol or _c_name_default(fn)
        self.shape_in = [tuple(fn.size_in(i)) for i in range(fn.n_in())]
        self.shape_out = [tuple(fn.size_out(i)) for i in range(fn.n_out())]
        self.inputs = [np.zeros(int(np.prod(s))) for s in self.shape_in]
        self.outputs = [np.zeros(int(np.prod(s))) for s in self.shape_out]
        self._dense = _dense_wrapper(fn, self._c_name)
        self.compiled = False
        if _library is not None:
            self._bind(_library)
        elif compile and _try_compile:
            compiler, reason = find_compiler()
            if compiler is None:
                _warn_fallback(reason)
            else:
                try:
                    self._bind(_build_library([self._dense], compiler,
                                              extra_flags=self._extra_flags))
                except (OSError, RuntimeError) as e:
                    _warn_fallback(str(e))

    # -- construction ---------------------------------------------------------------------
    def _bind(self, lib: ctypes.CDLL) -> None:
        name = self._c_name
        work = getattr(lib, f"{name}_work")
        work.restype = ctypes.c_int
        sz = [_casadi_int(0) for _ in range(4)]
        work(*(ctypes.byref(s) for s in sz))
        sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sz)
        checkout = getattr(lib, f"{name}_checkout")
        checkout.restype = ctypes.c_int
        self._mem = int(checkout())
        self._release = getattr(lib, f"{name}_release")
        self._arg = (ctypes.c_void_p * sz_arg)()
        self._res = (ctypes.c_void_p * sz_res)()
        for i, buf in enumerate(self.inputs):
            self._arg[i] = buf.ctypes.data
        for i, buf in enumerate(self.outputs):
            self._res[i] = buf.ctypes.data
        self._iw = (_casadi_int * sz_iw)()
        self._w = (ctypes.c_double * sz_w)()
        cfun = getattr(lib, name)
        cfun.restype = ctypes.c_int
        cfun.argtypes = None  # arguments are ctypes objects already: no per-call conversion
        self._cfun = cfun
        self._lib = lib  # keeps the library loaded while the instance lives
        self.compiled = True

    def clone(self) -> CompiledFunction:
        """A new instance on the same compiled library with its own buffers (for another thread
        or another solver); no code generation, no compilation."""
        new = object.__new__(CompiledFunction)
        new.fn, new.name, new._dense = self.fn, self.name, self._dense
        new._compile_requested, new._c_name = self._compile_requested, self._c_name
        new._extra_flags = self._extra_flags
        new.shape_in, new.shape_out = self.shape_in, self.shape_out
        new.inputs = [np.zeros_like(b) for b in self.inputs]
        new.outputs = [np.zeros_like(b) for b in self.outputs]
        new.compiled = False
        if self.compiled:
            new._bind(self._lib)
        return new

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self.fn.serialize(), self._compile_requested, self._extra_flags))

    def __del__(self) -> None:
        release = getattr(self, "_release", None)
        if release is not None:
            # At interpreter shutdown ctypes (and this module's globals, contextlib among them)
            # may already be torn down: a plain try, which needs no global
            try:  # noqa: SIM105 (contextlib may be gone at shutdown)
                release(self._mem)
            except Exception:
                pass

    def __repr__(self) -> str:
        how = "compiled" if self.compiled else "vm"
        return f"CompiledFunction({self.name!r}, {how})"

    # -- evaluation -----------------------------------------------------------------------
    def eval(self) -> list[np.ndarray]:
        """Evaluate on the current :attr:`inputs`; return :attr:`outputs` (internal buffers)."""
        if self.compiled:
            if self._cfun(self._arg, self._res, self._iw, self._w, self._mem):
                raise RuntimeError(f"{self.name}: evaluation failed")
        else:
            res = self._dense.call([ca.DM(b.reshape(s, order="F"))
                                    for b, s in zip(self.inputs, self.shape_in, strict=True)])
            for out, r in zip(self.outputs, res, strict=True):
                out[:] = r.full().ravel(order="F")
        return self.outputs

    def bind(self, inputs: Sequence[np.ndarray],
             outputs: Sequence[np.ndarray]) -> Callable[[], Any]:
        """A zero-argument evaluator reading ``inputs`` and writing ``outputs`` in place.

        The buffers are the caller's: contiguous float64 vectors of ``numel_in(i)`` and
        ``numel_out(i)`` entries (checked here, once).  Several bindings of one function
        (e.g. two that swap input and output buffers) avoid copying between calls.  The
        evaluator shares this instance's work arrays, so bindings must not run concurrently.
        """
        bufs = [*inputs, *outputs]
        sizes = [b.size for b in (*self.inputs, *self.outputs)]
        if len(bufs) != len(sizes):
            raise ValueError(f"{self.name}: expected {len(self.inputs)} inputs and "
                             f"{len(self.outputs)} outputs")
        for k, (buf, n) in enumerate(zip(bufs, sizes, strict=True)):
            if not (isinstance(buf, np.ndarray) and buf.dtype == np.float64 and buf.size == n
                    and buf.flags.c_contiguous and buf.flags.writeable):
                raise ValueError(f"{self.name}: buffer {k} must be a writeable contiguous "
                                 f"float64 array of {n} entries")
        if not self.compiled:
            def run_vm() -> Any:
                res = self._dense.call([ca.DM(b.reshape(s, order="F")) for b, s in
                                        zip(inputs, self.shape_in, strict=True)])
                for out, r in zip(outputs, res, strict=True):
                    out[:] = r.full().ravel(order="F")
                return 0
            return run_vm
        arg = (ctypes.c_void_p * len(self._arg))(*(b.ctypes.data for b in inputs))
        res = (ctypes.c_void_p * len(self._res))(*(b.ctypes.data for b in outputs))
        cfun, iw, w, mem = self._cfun, self._iw, self._w, self._mem
        call = _trampoline()
        if call is not None:
            binding = _Binding(ctypes.cast(cfun, ctypes.c_void_p).value, ctypes.addressof(arg),
                               ctypes.addressof(res), ctypes.addressof(iw),
                               ctypes.addressof(w), mem)
            run_fast = functools.partial(call, ctypes.byref(binding))
            # the buffers, pointer arrays, work arrays and this library stay alive with it
            run_fast.keepalive = (bufs, arg, res, iw, w, binding, self._lib)  # type: ignore
            return run_fast

        def run(keepalive: list[np.ndarray] = bufs) -> Any:  # noqa: B006 - holds the buffers
            return cfun(arg, res, iw, w, mem)
        return run

    def call_into(self, args: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Evaluate at ``args`` and return the output buffers (views, overwritten next call).

        Parameters
        ----------
        args : sequence of numpy.ndarray
            One contiguous float64 vector of ``numel_in(i)`` entries per input (column-major).
        """
        for buf, a in zip(self.inputs, args, strict=True):
            buf[:] = a
        return self.eval()

    def __call__(self, *args: Any) -> tuple[np.ndarray, ...]:
        """Evaluate at ``args`` (array-likes, flattened column-major); return output copies."""
        if len(args) != len(self.inputs):
            raise TypeError(f"{self.name}: expected {len(self.inputs)} arguments, "
                            f"got {len(args)}")
        for i, (buf, a) in enumerate(zip(self.inputs, args, strict=True)):
            arr = np.asarray(a, dtype=float)
            if arr.size != buf.size:
                raise ValueError(f"{self.name}: argument {i} ({self.fn.name_in(i)}) must have "
                                 f"{buf.size} entries (shape {self.shape_in[i]}), got shape "
                                 f"{arr.shape}")
            buf[:] = arr.reshape(-1, order="F")
        return tuple(o.copy() for o in self.eval())


def _c_name_default(fn: ca.Function) -> str:
    return _c_name(f"rl_{fn.name()}")


def _rebuild(serialized: str, compile: bool, extra_flags: Sequence[str] = ()
             ) -> CompiledFunction:
    return CompiledFunction(ca.Function.deserialize(serialized), compile=compile,
                            extra_flags=extra_flags)


def compile_library(fns: Sequence[ca.Function], *, extra_source: str = "",
                    extra_flags: Sequence[str] = ()) -> ctypes.CDLL:
    """Compile ``fns`` (dense wrappers named ``rl_<name>``) and hand-written C into one cached
    library, for C that calls the generated functions directly (the native walk).

    ``extra_source`` is appended to the generated file, so it sees the ``casadi_real`` and
    ``casadi_int`` types and the ``rl_<name>`` / ``rl_<name>_work`` functions.  Raises
    RuntimeError when there is no compiler or compilation fails (no VM fallback here).
    ``extra_flags`` follow :data:`COMPILE_FLAGS` (and enter the cache key).
    """
    names = [_c_name_default(f) for f in fns]
    if len(set(names)) != len(names):
        raise ValueError(f"fns: function names must be distinct, got {[f.name() for f in fns]}")
    compiler, reason = find_compiler()
    if compiler is None:
        raise RuntimeError(reason)
    wrappers = [_dense_wrapper(f, n) for f, n in zip(fns, names, strict=True)]
    return _build_library(wrappers, compiler, extra_source, extra_flags)


def compile_c(source: str, name: str, *, extra_flags: Sequence[str] = ()) -> ctypes.CDLL:
    """Compile hand-written C ``source`` (no generated functions) into a cached library named
    after ``name`` and load it; RuntimeError when there is no compiler or it fails."""
    compiler, reason = find_compiler()
    if compiler is None:
        raise RuntimeError(reason)
    return _compile_source(source, name, compiler, extra_flags)


def compile_functions(fns: Sequence[ca.Function], *,
                      compile: bool = True) -> list[CompiledFunction]:
    """Compile several Functions into one shared library (one compiler run).

    Returns one :class:`CompiledFunction` per input, in order.  Names must be distinct.
    """
    names = [_c_name_default(f) for f in fns]
    if len(set(names)) != len(names):
        raise ValueError(f"fns: function names must be distinct, got {[f.name() for f in fns]}")
    lib = None
    if compile and fns:
        compiler, reason = find_compiler()
        if compiler is None:
            _warn_fallback(reason)
        else:
            wrappers = [_dense_wrapper(f, n) for f, n in zip(fns, names, strict=True)]
            try:
                lib = _build_library(wrappers, compiler)
            except (OSError, RuntimeError) as e:
                _warn_fallback(str(e))
    return [CompiledFunction(f, compile=compile, _library=lib, _symbol=n, _try_compile=False)
            for f, n in zip(fns, names, strict=True)]
