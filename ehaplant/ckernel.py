"""The plant kernel compiled from C (``ckernel.c``, a line-for-line port of
``kernel_functions.py``): the Python kernel's results bit for bit, without numba.

:func:`c_kernel` loads, in this order, the first that works:

1. ``_ckernel.so`` next to this file: an FMU built by ``eha build`` carries it (compiled at
   build time), so a host needs no compiler;
2. ``ckernel-<hash>.so`` in the user's cache folder (``$XDG_CACHE_HOME/eha-cosim``, default
   ``~/.cache/eha-cosim``), compiled there on first use with the system C compiler
   (``$CC``, ``cc`` or ``gcc``; about 0.3 s) — the file name carries the hash of the
   source, the compiler and the flags;

and returns ``None`` when neither can be had (the Python or numba kernel then). Where
Python's headers are installed, the library is compiled as a CPython extension module of
the stable ABI too (any CPython >= 3.11 imports it) and the kernel's functions are the
module's (about 0.4 µs per call); without them, or where the import fails, the same C
functions are called through ctypes (about 1.5 µs more per call, the same results). The
functions take the same arguments as the Python kernel's and return the same tuples; ``P``
and ``atol`` must come from this kernel's ``pack``: a tuple of the values that also holds a C
copy of them and a result buffer of its own (each core packs its own constants, so two
instances never share one). Standard library only, like the Python kernel.
"""
from __future__ import annotations

import ctypes
import hashlib
import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path
from types import SimpleNamespace

__all__ = ["c_kernel", "ctypes_kernel", "compile_library", "python_flags", "SOURCE", "CFLAGS",
           "LIBRARY"]

SOURCE = Path(__file__).with_name("ckernel.c")
#: the prebuilt library an FMU carries next to this file
LIBRARY = "_ckernel.so"
# IEEE arithmetic as Python does it: no contraction into fused multiply-adds, no fast math
CFLAGS = ("-shared", "-fPIC", "-O2", "-g0", "-ffp-contract=off", "-fno-fast-math", "-Wall")

_D = ctypes.c_double
_VP = ctypes.c_void_p
_loaded: list = []


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def python_flags() -> tuple[str, ...]:
    """The flags that make the library a CPython extension module of the stable ABI (3.11),
    or ``()`` where this Python's headers are not installed (or it is not CPython)."""
    include = sysconfig.get_path("include")
    if sys.implementation.name != "cpython" or not include \
            or not os.path.isfile(os.path.join(include, "Python.h")):
        return ()
    return ("-DEHA_PYTHON_MODULE", "-DPy_LIMITED_API=0x030B0000", "-I" + include)


def compile_library(target: Path, cc: str | None = None, python: bool = True) -> Path:
    """Compile ``ckernel.c`` into ``target`` (atomically): also an extension module where
    ``python`` and :func:`python_flags` allow (a plain library where that compile fails);
    ``RuntimeError`` if it cannot be compiled at all."""
    cc = cc or _compiler()
    if cc is None:
        raise RuntimeError("no C compiler ($CC, cc or gcc) to build the C kernel")
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".ckernel-", suffix=".so")
    os.close(fd)
    try:
        flag_sets = ([python_flags()] if python and python_flags() else []) + [()]
        for extra in flag_sets:
            proc = subprocess.run([cc, *CFLAGS, *extra, "-o", tmp, str(SOURCE), "-lm"],
                                  capture_output=True, text=True, timeout=120)
            if proc.returncode == 0:
                break
        else:
            raise RuntimeError(f"compiling {SOURCE} failed:\n{proc.stderr[-2000:]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def _library() -> ctypes.CDLL | None:
    prebuilt = Path(__file__).with_name(LIBRARY)
    if prebuilt.is_file():
        try:
            return ctypes.CDLL(str(prebuilt))
        except OSError:
            pass                               # built for another machine: compile below
    cc = _compiler()
    if cc is None or not SOURCE.is_file():
        return None
    key = hashlib.sha256(SOURCE.read_bytes() + b"\0" + cc.encode() + b"\0"
                         + " ".join(CFLAGS + python_flags()).encode()).hexdigest()[:16]
    from .kernel import cache_root
    for folder in (cache_root(), None):
        try:
            if folder is None:                 # no writable cache folder: this process only
                folder = Path(tempfile.mkdtemp(prefix="eha-ckernel-"))
            target = folder / f"ckernel-{key}.so"
            if not target.is_file():
                compile_library(target, cc)
            return ctypes.CDLL(str(target))
        except (OSError, RuntimeError, subprocess.SubprocessError):
            continue
    return None


def _extension(path: str):
    """The library at ``path`` imported as the extension module ``_ckernel``, or ``None``
    (compiled without Python's headers, or not importable by this Python)."""
    try:
        spec = importlib.util.spec_from_file_location("_ckernel", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return None
    return module


def _bind(lib, name, *doubles_then_pointers):
    fn = getattr(lib, name)
    fn.restype = None
    fn.argtypes = list(doubles_then_pointers)
    return fn


class Packed(tuple):
    """The C kernel's ``P`` and ``atol``: the values (a tuple), a C copy of them at ``addr``
    and a result buffer of its own (``out``, at ``oaddr``). A copy or a pickle is packed
    anew (its own buffers). Standard library only."""

    def __reduce__(self):
        return packed, (tuple(self),)


def packed(values) -> Packed:
    """``values`` as the C kernel's ``P`` or ``atol`` (the kernel's ``pack``)."""
    a = Packed(float(v) for v in values)
    a.data = (_D * max(1, len(a)))(*a)
    a.addr = ctypes.addressof(a.data)
    a.out = (_D * 16)()
    a.oaddr = ctypes.addressof(a.out)
    return a


def _make(lib, ext=None) -> SimpleNamespace:
    """The kernel's namespace: the functions of the extension module ``ext`` where it is
    given, else ctypes calls into ``lib`` (the same C functions)."""
    from . import kernel as K

    py = K.python_kernel
    n = lib.eha_n_constants()
    if n != K.INDEX.N:
        raise RuntimeError(f"the C kernel has {n} constants, the Python kernel {K.INDEX.N}")

    d12 = [_D] * 10 + [_VP, _VP, _VP]
    c_adv = _bind(lib, "eha_advance", *d12)
    c_advo = _bind(lib, "eha_advance_outputs", *d12)
    c_gam = _bind(lib, "eha_gammas", _D, _D, _D, _D, _VP, _VP)
    c_rhs = _bind(lib, "eha_rhs", *([_D] * 6 + [_VP, _VP]))
    c_jac = _bind(lib, "eha_jac", *([_D] * 6 + [_VP, _VP]))
    c_rodas = _bind(lib, "eha_rodas_step", *([_D] * 7 + [_VP, _VP]))
    c_bulk = _bind(lib, "eha_bulk_modulus", _D, _VP, _VP)
    c_fric = _bind(lib, "eha_friction", _D, _VP, _VP)
    c_pocv = _bind(lib, "eha_pocv", _D, _D, _VP, _VP)
    c_relief = _bind(lib, "eha_relief", _D, _VP, _VP)
    c_stop = _bind(lib, "eha_end_stop", _D, _D, _VP, _VP)

    def advance(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol, P):
        c_adv(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol.addr, P.addr, P.oaddr)
        o = P.out
        return (o[0], o[1], o[2], o[3], o[4], int(o[5]), int(o[6]), int(o[7]))

    def advance_outputs(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol, P):
        c_advo(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol.addr, P.addr, P.oaddr)
        o = P.out
        return (o[0], o[1], o[2], o[3], o[4], int(o[5]), int(o[6]), int(o[7]),
                o[8], o[9], o[10], o[11])

    def gammas(x, v, p1, p2, P):
        c_gam(x, v, p1, p2, P.addr, P.oaddr)
        return tuple(P.out[:4])

    def rhs(x, v, p1, p2, omega, d, P):
        c_rhs(x, v, p1, p2, omega, d, P.addr, P.oaddr)
        return tuple(P.out[:4])

    def jac(x, v, p1, p2, omega, d, P):
        c_jac(x, v, p1, p2, omega, d, P.addr, P.oaddr)
        return tuple(P.out[:12])

    def rodas_step(y0, y1, y2, y3, omega, d, h, P):
        c_rodas(y0, y1, y2, y3, omega, d, h, P.addr, P.oaddr)
        return tuple(P.out[:8])

    def bulk_modulus(p, P):
        c_bulk(p, P.addr, P.oaddr)
        return tuple(P.out[:2])

    def friction(v, P):
        c_fric(v, P.addr, P.oaddr)
        return tuple(P.out[:2])

    def pocv(pi, pj, P):
        c_pocv(pi, pj, P.addr, P.oaddr)
        return tuple(P.out[:3])

    def relief(pi, P):
        c_relief(pi, P.addr, P.oaddr)
        return tuple(P.out[:2])

    def end_stop(x, v, P):
        c_stop(x, v, P.addr, P.oaddr)
        return tuple(P.out[:3])

    functions = dict(pocv=pocv, relief=relief, friction=friction, end_stop=end_stop,
                     bulk_modulus=bulk_modulus, rhs=rhs, jac=jac, rodas_step=rodas_step,
                     advance=advance, advance_outputs=advance_outputs, gammas=gammas)
    if ext is not None:
        if ext.N_CONSTANTS != K.INDEX.N:
            raise RuntimeError(f"the C kernel's module has {ext.N_CONSTANTS} constants, the "
                               f"Python kernel {K.INDEX.N}")
        functions = {name: getattr(ext, name) for name in functions}
    # the four that take no P are the Python kernel's (they are internal to the C code)
    return SimpleNamespace(orifice=py.orifice, smooth_step=py.smooth_step, lu=py.lu,
                           solve=py.solve, **functions, pack=packed, name="c", module=None,
                           library=lib, binding="ctypes" if ext is None else "extension")


def c_kernel() -> SimpleNamespace | None:
    """The C kernel, or ``None`` when there is neither a prebuilt library nor a compiler:
    the extension module's functions where the library is one, else ctypes calls."""
    if not _loaded:
        lib = _library()
        _loaded.append(_make(lib, _extension(lib._name)) if lib is not None else None)
    return _loaded[0]


def ctypes_kernel() -> SimpleNamespace | None:
    """The C kernel's functions called through ctypes (the binding where Python's headers
    are missing), on the library :func:`c_kernel` loaded; for tests and benchmarks."""
    k = c_kernel()
    return None if k is None else _make(k.library)

