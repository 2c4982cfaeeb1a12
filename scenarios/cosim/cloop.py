"""The master's macro steps in C (``cloop.c``), compiled on first use; else ``None``.

:func:`load` compiles ``cloop.c`` with the system C compiler (``$CC``, else ``cc``, ``gcc``
or ``clang``) into the user's cache folder (``$XDG_CACHE_HOME/eha-cosim``, default
``~/.cache/eha-cosim``), once per source, compiler and flags (the file name carries their
hash; :func:`ehaplant.cache.cached_library`), and loads it. Without a compiler, or if
compiling or loading fails, it returns ``None`` and the master runs its generated Python
loop: the same calls, the same results. ``EHA_MASTER_LOOP=python`` asks for the Python loop.
"""
from __future__ import annotations

import ctypes
import os
from pathlib import Path

from ehaplant.cache import cached_library

__all__ = ["load", "Op", "Stop", "OP_COPY", "OP_SET", "OP_DO", "OP_GET", "OP_HOLD", "ENV"]

SOURCE = Path(__file__).with_name("cloop.c")
ENV = "EHA_MASTER_LOOP"
# no contraction into fused multiply-adds: t = start + k*h as Python computes it
CFLAGS = ("-shared", "-fPIC", "-O2", "-g0", "-ffp-contract=off", "-fno-fast-math", "-Wall")
OP_COPY, OP_SET, OP_DO, OP_GET, OP_HOLD = range(5)


class Op(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_longlong), ("every", ctypes.c_longlong),
                ("fn", ctypes.c_void_p), ("c", ctypes.c_void_p), ("vr", ctypes.c_void_p),
                ("n", ctypes.c_longlong), ("src_row", ctypes.c_longlong),
                ("src", ctypes.c_longlong), ("dst", ctypes.c_longlong), ("step", ctypes.c_double)]


class Stop(ctypes.Structure):
    _fields_ = [("k", ctypes.c_longlong), ("op", ctypes.c_longlong), ("status", ctypes.c_longlong)]


_loaded: list = []


def load():
    """The compiled loop's ``eha_segment`` function, or ``None`` (the Python loop then)."""
    if os.environ.get(ENV, "").strip().lower() == "python":
        return None
    if not _loaded:
        lib = cached_library(SOURCE, "cloop", [CFLAGS], ctypes.CDLL)
        fn = getattr(lib, "eha_segment", None) if lib is not None else None
        if fn is not None:
            fn.restype = ctypes.c_int
            fn.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong,
                           ctypes.c_longlong, ctypes.c_longlong, ctypes.c_longlong,
                           ctypes.c_void_p, ctypes.c_longlong, ctypes.c_double,
                           ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p]
        _loaded.append(fn)
    return _loaded[0]
