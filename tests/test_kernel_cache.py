"""The numba kernel is cached on disk: a second process loads it instead of compiling.

numba's dispatchers count their cache hits and misses (``dispatcher.stats``); two fresh
processes share a cache folder (``NUMBA_CACHE_DIR``): the first compiles and writes,
the second only reads. The cache survives another copy of the package (an FMU extracted
into a new temporary folder): the kernel runs from a content-addressed copy of its source
in the user's cache folder (``XDG_CACHE_HOME``). Where that folder cannot be written the
kernel compiles without a cache, with no error. The Python kernel and a test's decorated
kernel are plain modules of their own and are not affected.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ehaplant.kernel import FUNCTIONS, make_kernel, python_kernel

ROOT = Path(__file__).resolve().parent.parent

PROBE = """
import json
from ehaplant import Plant
from ehaplant.kernel import compiled_kernel
k = compiled_kernel()
p = Plant(kernel=k, rtol=1e-8)
p.step_outputs(0.0, 1e-3, 100.0, 0.0)
p.step(1e-3, 1e-3, 100.0, 0.0)
k.gammas(0.0, 0.0, 1e6, 1e6, p._P)
import ehaplant
out = {f: [sum(getattr(k, f).stats.cache_hits.values()),
           sum(getattr(k, f).stats.cache_misses.values())]
       for f in ("advance_outputs", "gammas", "advance")}
out["_source"] = k.cache_source and str(k.cache_source)
out["_package"] = ehaplant.__file__
print(json.dumps(out))
"""


def _probe(cache: Path, *, root: Path = ROOT, xdg: Path | None = None,
           numba_dir: bool = True) -> dict:
    env = dict(os.environ, XDG_CACHE_HOME=str(xdg or cache / "xdg"),
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("NUMBA_CACHE_DIR", None)
    if numba_dir:
        env["NUMBA_CACHE_DIR"] = str(cache)
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                          timeout=600, cwd=root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return {k: v for k, v in out.items() if not k.startswith("_")}, out


def test_a_second_process_loads_the_numba_kernel_from_the_cache(numba_kernel, tmp_path):
    first, _ = _probe(tmp_path)
    assert all(misses > 0 and hits == 0 for hits, misses in first.values()), first
    assert any(tmp_path.rglob("*.nbi")), "numba wrote no cache index"
    second, _ = _probe(tmp_path)
    assert all(hits > 0 and misses == 0 for hits, misses in second.values()), second


def _package_copy(dest: Path) -> Path:
    """The plant package alone in a new folder, as an FMU extraction has it."""
    shutil.copytree(ROOT / "ehaplant", dest / "ehaplant",
                    ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def test_the_cache_survives_a_new_extraction_folder(numba_kernel, tmp_path):
    xdg = tmp_path / "xdg"
    one, two = _package_copy(tmp_path / "extract1"), _package_copy(tmp_path / "extract2")
    first, info1 = _probe(tmp_path, root=one, xdg=xdg, numba_dir=False)
    assert info1["_package"].startswith(str(one))
    assert all(misses > 0 and hits == 0 for hits, misses in first.values()), first
    second, info2 = _probe(tmp_path, root=two, xdg=xdg, numba_dir=False)
    assert info2["_package"].startswith(str(two))
    assert all(hits > 0 and misses == 0 for hits, misses in second.values()), second
    # one content-addressed copy of the source, numba's cache beside it, none in the copies
    source = Path(info1["_source"])
    assert info2["_source"] == str(source) and source.parent.parent == xdg / "eha-cosim"
    assert source.read_bytes() == (ROOT / "ehaplant" / "kernel_functions.py").read_bytes()
    assert any(source.parent.glob("__pycache__/*.nbi"))
    assert not any(one.rglob("*.nbi")) and not any(two.rglob("*.nbi"))


def test_an_unwritable_cache_folder_compiles_without_a_cache(numba_kernel, tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the cache folder would be")
    root = _package_copy(tmp_path / "extract")
    stats, info = _probe(tmp_path, root=root, xdg=blocker / "cache", numba_dir=False)
    assert info["_source"] is None                        # no cached copy, and no error
    assert all(hits == 0 for hits, _ in stats.values()), stats
    assert not any(tmp_path.rglob("*.nbi"))


def test_every_kernel_has_every_function():
    assert {f for f in FUNCTIONS if callable(getattr(python_kernel, f))} == set(FUNCTIONS)
    assert python_kernel.name == "python" and python_kernel.pack is tuple


def test_a_decorated_kernel_is_a_module_of_its_own():
    calls = []

    def count(fn):
        def wrapper(*a):
            calls.append(fn.__name__)
            return fn(*a)
        return wrapper

    k = make_kernel(count)
    assert k.module is not python_kernel.module
    P = __import__("ehaplant").EhaParams().kernel()
    assert k.rhs(0.0, 0.0, 1e6, 1e6, 10.0, 0.0, P) == python_kernel.rhs(0.0, 0.0, 1e6, 1e6, 10.0,
                                                                        0.0, P)
    assert calls.count("rhs") == 1 and calls.count("pocv") == 2 and calls.count("relief") == 2
    calls.clear()
    python_kernel.rhs(0.0, 0.0, 1e6, 1e6, 10.0, 0.0, P)
    assert calls == []


def test_the_kernel_choice(monkeypatch):
    from ehaplant import kernel as K
    for value in (" python ", "PYTHON"):
        monkeypatch.setenv("EHA_KERNEL", value)
        assert K.default_kernel() is python_kernel
    # unset or empty is auto: the C kernel in every host where it can be had
    c = K.c_kernel()
    for prefer in (False, True):
        monkeypatch.setattr(K, "_prefer_compiled", prefer)
        for value in ("", " auto ", "c", " C "):
            monkeypatch.setenv("EHA_KERNEL", value)
            assert K.kernel_choice() in ("auto", "c")
            assert K.default_kernel() is (c or python_kernel)
    monkeypatch.delenv("EHA_KERNEL")
    assert K.default_kernel() is (c or python_kernel)
    monkeypatch.setattr(K, "_prefer_compiled", False)
    compiled = K.compiled_kernel()
    if compiled is not None:                      # numba asked for: in any host
        monkeypatch.setenv("EHA_KERNEL", "numba")
        assert K.default_kernel() is compiled
    monkeypatch.setenv("EHA_KERNEL", "fortran")
    with pytest.raises(ValueError, match="EHA_KERNEL must be 'auto', 'c', 'numba' or 'python'"):
        K.default_kernel()


def test_without_the_c_kernel_auto_is_numba_in_eha_and_python_elsewhere(monkeypatch):
    """No prebuilt C kernel and no compiler: auto takes numba where eha asked for it
    (prefer_compiled) and not in a native host, else the Python kernel; c or numba asked for
    explicitly but not to be had is an error that names EHA_KERNEL and the fix."""
    from ehaplant import kernel as K
    assert not K.in_native_host()                 # pytest runs in a Python process
    monkeypatch.setattr(K, "c_kernel", lambda: None)
    monkeypatch.setenv("EHA_KERNEL", "auto")
    monkeypatch.setattr(K, "_prefer_compiled", False)
    assert K.default_kernel() is python_kernel
    monkeypatch.setattr(K, "_prefer_compiled", True)
    assert K.default_kernel() is (K.compiled_kernel() or python_kernel)
    monkeypatch.setattr(K, "in_native_host", lambda: True)
    assert K.default_kernel() is python_kernel
    monkeypatch.setenv("EHA_KERNEL", "c")
    with pytest.raises(RuntimeError, match="EHA_KERNEL=c but the C kernel cannot be had.*"
                                           "unset EHA_KERNEL"):
        K.default_kernel()
    monkeypatch.setattr(K, "compiled_kernel", lambda: None)
    monkeypatch.setattr(K, "in_native_host", lambda: False)
    monkeypatch.setenv("EHA_KERNEL", "numba")
    with pytest.raises(RuntimeError, match="EHA_KERNEL=numba but numba does not import: "
                                           "install it .*or unset EHA_KERNEL"):
        K.default_kernel()


def test_a_python_process_is_not_a_native_host():
    code = "from ehaplant.kernel import in_native_host; print(in_native_host())"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).resolve().parents[1]).stdout
    assert out.strip() == "False"
