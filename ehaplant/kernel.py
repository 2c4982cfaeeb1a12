"""The plant's numerical kernel: component laws, right-hand side, Jacobian, Rodas4.

Written once, in scalar arithmetic (``ehaplant/kernel_functions.py``), so that the
same source runs as plain Python (standard library only) and compiled by numba; and ported
line for line to C (``ehaplant/ckernel.c``, :mod:`ehaplant.ckernel`), with the same results
bit for bit. ``EHA_KERNEL=auto`` (the default) takes the C kernel where it can be had (prebuilt
in an FMU, or compiled once per machine), else numba or the Python kernel; ``c``, ``numba``
or ``python`` force one (:func:`default_kernel`). Vectors of the 4-state model ``[x, v, p1, p2]`` are unrolled
into scalars: that is the fastest form for both.

``make_kernel(decorate)`` builds the kernel with ``decorate`` applied to every
function (identity, ``numba.njit`` or a test's wrapper): it executes
``kernel_functions.py`` as a module of its own with that decoration, so the
functions call each other through module globals. The numba kernel is cached on
disk once per machine, not per process or per FMU extraction folder: numba keys its
cache on the source file's path and time stamp, so the numba kernel is executed from a
copy of the source at a path named by its SHA-256 in the user's cache folder
(``$XDG_CACHE_HOME/eha-cosim`` or ``~/.cache/eha-cosim``), written once and never
rewritten, and numba's cache lives beside that copy (``NUMBA_CACHE_DIR`` still chooses
numba's folder). Only the first process after a change of the source compiles. When
no cache folder is writable, the kernel is compiled without caching (no error). ``P`` is
``EhaParams.kernel()`` in the form ``kernel.pack(P)`` gives (a tuple; a float64 array for
numba, faster to pass); its entries are addressed by name, ``P[INDEX.WMAX]`` (the
``I_<name>`` constants of ``kernel_functions.py``).
"""
from __future__ import annotations

import hashlib
import importlib.util
import itertools
import os
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

from .cache import cache_root

__all__ = ["make_kernel", "python_kernel", "compiled_kernel", "default_kernel", "kernel_named",
           "kernel_choice", "in_native_host", "CHOICES",
           "STATUS_OK", "STATUS_STEP_TOO_SMALL", "STATUS_NONFINITE", "FUNCTIONS", "INDEX"]

STATUS_OK = 0
STATUS_STEP_TOO_SMALL = 1
STATUS_NONFINITE = 2

#: the kernel's functions, as attributes of every kernel
FUNCTIONS = ("orifice", "smooth_step", "pocv", "relief", "friction", "end_stop", "bulk_modulus",
             "rhs", "jac", "lu", "solve", "rodas_step", "advance", "advance_outputs", "gammas")

_SOURCE = Path(__file__).with_name("kernel_functions.py")
_copies = itertools.count()


def make_kernel(decorate, module_name: str | None = None, source: Path = _SOURCE) -> SimpleNamespace:
    """The kernel functions, each wrapped by ``decorate``, as a namespace.

    ``module_name`` names the module the functions live in; by default a new private
    name per call. ``source`` is the file executed (a copy of ``kernel_functions.py``).
    """
    name = module_name or f"ehaplant._kernel_{next(_copies)}"
    spec = importlib.util.spec_from_file_location(name, source)
    module = importlib.util.module_from_spec(spec)
    module.DECORATE = decorate
    sys.modules[name] = module            # numba resolves the functions' globals by module
    spec.loader.exec_module(module)
    return SimpleNamespace(**{f: getattr(module, f) for f in FUNCTIONS}, pack=tuple,
                           name="custom", module=module)


def _identity(fn):
    return fn


python_kernel = make_kernel(_identity, "ehaplant._kernel_python")
python_kernel.name = "python"

#: the index of every constant in ``P`` by name (``INDEX.A1 == 0`` …, the ``I_<name>``
#: globals of ``kernel_functions.py``), and ``INDEX.N``, the length of ``P``
INDEX = SimpleNamespace(N=python_kernel.module.N_CONSTANTS,
                        **{k[2:]: v for k, v in vars(python_kernel.module).items()
                           if k.startswith("I_")})

_compiled = None


def stable_source() -> Path | None:
    """The kernel source at a content-addressed path in the user's cache folder
    (``<cache>/kernel-<sha256[:16]>/kernel_functions.py``), or ``None`` when it cannot be
    written. An existing copy is used only if its bytes equal the source, and is never
    rewritten (its time stamp is part of numba's cache key)."""
    data = _SOURCE.read_bytes()
    try:
        folder = cache_root() / f"kernel-{hashlib.sha256(data).hexdigest()[:16]}"
        target = folder / _SOURCE.name
        if target.is_file() and target.read_bytes() == data:
            return target
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".kernel-", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            try:
                os.link(tmp, target)          # never replaces another process's copy
            except FileExistsError:
                if target.read_bytes() != data:   # a damaged copy: replace it
                    os.replace(tmp, target)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return target if target.read_bytes() == data else None
    except (OSError, RuntimeError):           # not writable, no home folder
        return None


def compiled_kernel():
    """The numba-compiled kernel, or ``None`` when numba is not installed."""
    global _compiled
    if _compiled is None:
        try:
            import numba
        except ImportError:
            return None
        import numpy as np

        source = stable_source()
        options = dict(fastmath=False, error_model="numpy")
        kernel = None
        if source is not None:
            try:
                kernel = make_kernel(numba.njit(cache=True, **options), "ehaplant._kernel_numba",
                                     source)
            except RuntimeError:              # numba finds no writable cache folder
                kernel = None
        if kernel is None:
            kernel = make_kernel(numba.njit(cache=False, **options), "ehaplant._kernel_numba")
        kernel.cache_source = source if kernel.module.__file__ == str(source) else None
        _compiled = kernel
        _compiled.name = "numba"
        # constants as a float64 array: numba unboxes a 34-tuple in ~0.5 µs per call
        _compiled.pack = lambda values: np.array(values, dtype=np.float64)
    return _compiled


#: the values of ``EHA_KERNEL`` (unset or empty means ``auto``)
CHOICES = ("auto", "python", "numba", "c")


def c_kernel():
    """The plant kernel compiled from C (``ehaplant/ckernel.py``), or ``None``."""
    from .ckernel import c_kernel as load
    return load()


def kernel_named(name: str):
    """The kernel a state or a pickle names (``"c"``, ``"numba"``, ``"python"``), or the Python
    kernel (the same results) where that one cannot be had here."""
    kernel = c_kernel() if name == "c" else compiled_kernel() if name == "numba" else None
    return kernel or python_kernel


def in_native_host() -> bool:
    """Whether this Python was started inside a non-Python host process (a C host, Simulink,
    OMSimulator, the ``ecos`` CLI): by the FMU's native loading shim or a preloaded libpython.

    Seen from Python: the process's executable (``/proc/self/exe``) is not the interpreter
    ``sys.executable`` names, or the interpreter got no command line at all (``sys.orig_argv``
    is empty only when Python is embedded). Off Linux (no ``/proc``) only the second test
    applies.
    """
    if not getattr(sys, "orig_argv", [sys.executable]):
        return True
    if not sys.executable:
        return True
    try:
        return not os.path.samefile("/proc/self/exe", sys.executable)
    except OSError:
        return False


def kernel_choice() -> str:
    """``EHA_KERNEL``, normalised: ``auto`` (also when unset or empty), ``python`` or ``numba``;
    a :class:`ValueError` naming the variable and the fix for anything else."""
    choice = os.environ.get("EHA_KERNEL", "").strip().lower() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"EHA_KERNEL must be 'auto', 'c', 'numba' or 'python', got {choice!r}: "
                         "unset it (auto) or set one of these")
    return choice


_prefer_compiled = False


def prefer_compiled(on: bool = True) -> None:
    """Let ``EHA_KERNEL=auto`` take the numba kernel in this process (see
    :func:`default_kernel`); the project's own commands call it, other hosts do not."""
    global _prefer_compiled
    _prefer_compiled = bool(on)


def default_kernel():
    """The kernel selected by ``EHA_KERNEL``: ``auto`` (default, also when empty), ``c``,
    ``numba`` or ``python`` -- all with the same results.

    ``auto`` is the C kernel (``ehaplant/ckernel.py``: prebuilt in an FMU, else compiled once
    per machine with the system C compiler) in every host. Without it (no prebuilt library
    and no compiler), ``auto`` is the numba kernel when numba imports in a process whose
    owner asked for it with :func:`prefer_compiled` -- the project's own commands (``eha
    run`` and its workers) do -- and the Python kernel otherwise (numba costs a process about
    a second of start-up; host processes with numba used to abort at exit, because
    PythonFMU's binary released its Python state twice, which the native shim now prevents
    but the stock binary still does: docs/interop.md). ``c`` and ``numba`` fail with a
    :class:`RuntimeError` naming ``EHA_KERNEL`` when they cannot be had; anything else is a
    :class:`ValueError`.
    """
    choice = kernel_choice()
    if choice == "python":
        return python_kernel
    if choice in ("auto", "c"):
        k = c_kernel()
        if k is not None:
            return k
        if choice == "c":
            raise RuntimeError("EHA_KERNEL=c but the C kernel cannot be had: there is no "
                               "prebuilt library (an FMU built by eha build carries one) and no "
                               "C compiler ($CC, cc, gcc or clang); install one or unset EHA_KERNEL "
                               "(auto)")
    if choice == "auto" and (not _prefer_compiled or in_native_host()):
        return python_kernel
    k = compiled_kernel()
    if k is not None:
        return k
    if choice == "numba":
        raise RuntimeError("EHA_KERNEL=numba but numba does not import: install it "
                           "(pip install numba) or unset EHA_KERNEL (auto: numba when it "
                           "imports, else the Python kernel)")
    return python_kernel
