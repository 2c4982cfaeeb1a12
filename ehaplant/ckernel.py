"""The plant kernel compiled from C (``ckernel.c``, a line-for-line port of
``kernel_functions.py``): the Python kernel's results bit for bit, without numba.

:func:`c_kernel` loads, in this order, the first that works:

1. ``_ckernel.so`` next to this file: an FMU built by ``eha build`` carries it (compiled at
   build time), so a host needs no compiler;
2. ``ckernel-<hash>.so`` in the user's cache folder (``$XDG_CACHE_HOME/eha-cosim``, default
   ``~/.cache/eha-cosim``), compiled there on first use with the system C compiler
   (``$CC``, ``cc``, ``gcc`` or ``clang``; about 0.3 s) — the file name carries the hash of the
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
import importlib.util
import os
import sys
import sysconfig
from pathlib import Path
from types import SimpleNamespace

from .cache import cached_library

__all__ = ["c_kernel", "ctypes_kernel", "library_file", "python_flags", "SOURCE", "CFLAGS",
           "LIBRARY"]

SOURCE = Path(__file__).with_name("ckernel.c")
#: the prebuilt library an FMU carries next to this file
LIBRARY = "_ckernel.so"
# IEEE arithmetic as Python does it: no contraction into fused multiply-adds, no fast math
CFLAGS = ("-shared", "-fPIC", "-O2", "-g0", "-ffp-contract=off", "-fno-fast-math", "-Wall")

_D = ctypes.c_double
_VP = ctypes.c_void_p
_loaded: list = []


def python_flags() -> tuple[str, ...]:
    """The flags that make the library a CPython extension module of the stable ABI (3.11),
    or ``()`` where this Python's headers are not installed (or it is not CPython)."""
    include = sysconfig.get_path("include")
    if sys.implementation.name != "cpython" or not include \
            or not os.path.isfile(os.path.join(include, "Python.h")):
        return ()
    return ("-DEHA_PYTHON_MODULE", "-DPy_LIMITED_API=0x030B0000", "-I" + include)


def _flag_sets() -> list[tuple[str, ...]]:
    """Also an extension module where Python's headers are; a plain library where that
    compile fails."""
    extra = python_flags()
    return ([CFLAGS + extra] if extra else []) + [CFLAGS]


def library_file() -> Path | None:
    """The library compiled for this machine, in the cache folder (compiled now if it is not
    there yet; an FMU build puts it into the FMU), or ``None`` without a compiler."""
    return cached_library(SOURCE, "ckernel", _flag_sets(), Path)


def _library() -> ctypes.CDLL | None:
    prebuilt = Path(__file__).with_name(LIBRARY)
    if prebuilt.is_file():
        try:
            return ctypes.CDLL(str(prebuilt))
        except OSError:
            pass                               # built for another machine: compile below
    return cached_library(SOURCE, "ckernel", _flag_sets(), ctypes.CDLL)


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


#: the functions that take doubles and ``P`` and return floats: (doubles, results)
_PLAIN = {"gammas": (4, 4), "rhs": (6, 4), "jac": (6, 12), "rodas_step": (7, 8),
          "bulk_modulus": (1, 2), "friction": (1, 2), "pocv": (2, 3), "relief": (1, 2),
          "end_stop": (2, 3)}


def _plain(c_fn, nout: int):
    """A ctypes call of ``c_fn(*doubles, P's constants, P's result buffer)`` as the Python
    kernel's function: the first ``nout`` results as a tuple."""
    def call(*args):
        P = args[-1]
        c_fn(*args[:-1], P.addr, P.oaddr)
        return tuple(P.out[:nout])
    return call


def _make(lib, ext=None) -> SimpleNamespace:
    """The kernel's namespace: the functions of the extension module ``ext`` where it is
    given, else ctypes calls into ``lib`` (the same C functions)."""
    from . import kernel as K

    py = K.python_kernel
    n = lib.eha_n_constants()
    if n != K.INDEX.N:
        raise RuntimeError(f"the C kernel has {n} constants, the Python kernel {K.INDEX.N}")

    if ext is not None:
        if ext.N_CONSTANTS != K.INDEX.N:
            raise RuntimeError(f"the C kernel's module has {ext.N_CONSTANTS} constants, the "
                               f"Python kernel {K.INDEX.N}")
        functions = {name: getattr(ext, name) for name in (*_PLAIN, "advance", "advance_outputs")}
    else:
        functions = {name: _plain(_bind(lib, "eha_" + name, *[_D] * nd, _VP, _VP), nout)
                     for name, (nd, nout) in _PLAIN.items()}
        # the two the LFC/FLFC call every sample, written out (the factory's *args costs
        # about 0.3 µs more per call)
        c_gam = _bind(lib, "eha_gammas", *[_D] * 4, _VP, _VP)
        c_rhs = _bind(lib, "eha_rhs", *[_D] * 6, _VP, _VP)

        def gammas(x, v, p1, p2, P):
            c_gam(x, v, p1, p2, P.addr, P.oaddr)
            return tuple(P.out[:4])

        def rhs(x, v, p1, p2, omega, d, P):
            c_rhs(x, v, p1, p2, omega, d, P.addr, P.oaddr)
            return tuple(P.out[:4])

        d12 = [_D] * 10 + [_VP, _VP, _VP]
        c_adv = _bind(lib, "eha_advance", *d12)
        c_advo = _bind(lib, "eha_advance_outputs", *d12)

        def advance(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol, P):
            c_adv(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol.addr, P.addr, P.oaddr)
            o = P.out
            return (o[0], o[1], o[2], o[3], o[4], int(o[5]), int(o[6]), int(o[7]))

        def advance_outputs(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol, P):
            c_advo(y0, y1, y2, y3, omega, d, T, h, hmax, rtol, atol.addr, P.addr, P.oaddr)
            o = P.out
            return (o[0], o[1], o[2], o[3], o[4], int(o[5]), int(o[6]), int(o[7]),
                    o[8], o[9], o[10], o[11])

        functions.update(gammas=gammas, rhs=rhs, advance=advance,
                         advance_outputs=advance_outputs)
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

