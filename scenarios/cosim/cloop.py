"""The master's macro steps in C (``cloop.c``), compiled on first use; else ``None``.

:func:`load` compiles ``cloop.c`` with the system C compiler (``$CC``, else ``cc`` or
``gcc``) into the user's cache folder (``$XDG_CACHE_HOME/eha-cosim``, default
``~/.cache/eha-cosim``), once per source and compiler (the file name carries their hash),
and loads it. Without a compiler, or if compiling or loading fails, it returns ``None``
and the master runs its generated Python loop: the same calls, the same results.
``EHA_MASTER_LOOP=python`` asks for the Python loop.
"""
from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from ehaplant.kernel import cache_root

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


_loaded: dict[str, object] = {}


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _build(cc: str, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".cloop-", suffix=".so")
    os.close(fd)
    try:
        subprocess.run([cc, *CFLAGS, "-o", tmp, str(SOURCE)], check=True, capture_output=True,
                       timeout=120)
        os.replace(tmp, target)           # atomic: a concurrent process loads either copy
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load():
    """The compiled loop's ``eha_segment`` function, or ``None`` (the Python loop then)."""
    if os.environ.get(ENV, "").strip().lower() == "python":
        return None
    cc = _compiler()
    if cc is None:
        return None
    key = hashlib.sha256(SOURCE.read_bytes() + b"\0" + cc.encode() + b"\0"
                         + " ".join(CFLAGS).encode()).hexdigest()[:16]
    if key in _loaded:
        return _loaded[key]
    fn = None
    for folder in (cache_root(), None):
        try:
            if folder is None:                    # the cache folder is not writable
                folder = Path(tempfile.mkdtemp(prefix="eha-cloop-"))
            target = folder / f"cloop-{key}.so"
            if not target.is_file():
                _build(cc, target)
            lib = ctypes.CDLL(str(target))
            fn = lib.eha_segment
            break
        except (OSError, subprocess.SubprocessError):
            continue
    if fn is not None:
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.c_longlong, ctypes.c_longlong,
                       ctypes.c_longlong, ctypes.c_longlong, ctypes.c_void_p, ctypes.c_longlong,
                       ctypes.c_double, ctypes.c_double, ctypes.c_void_p, ctypes.c_void_p]
    _loaded[key] = fn
    return fn
