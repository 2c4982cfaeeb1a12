"""The numba kernel is cached on disk: a second process loads it instead of compiling.

numba's dispatchers count their cache hits and misses (``dispatcher.stats``); two fresh
processes share a cache folder (``NUMBA_CACHE_DIR``): the first compiles and writes,
the second only reads. The Python kernel and a test's decorated kernel are plain
modules of their own and are not affected.
"""
from __future__ import annotations

import json
import os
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
print(json.dumps({f: [sum(getattr(k, f).stats.cache_hits.values()),
                      sum(getattr(k, f).stats.cache_misses.values())]
                  for f in ("advance_outputs", "gammas", "advance")}))
"""


def _probe(cache: Path) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                          timeout=600, cwd=cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_numba_kernel_from_the_cache(numba_kernel, tmp_path):
    first = _probe(tmp_path)
    assert all(misses > 0 and hits == 0 for hits, misses in first.values()), first
    assert any(tmp_path.rglob("*.nbi")), "numba wrote no cache index"
    second = _probe(tmp_path)
    assert all(hits > 0 and misses == 0 for hits, misses in second.values()), second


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
    from ehaplant.kernel import default_kernel
    for value in ("", " python ", "PYTHON"):
        monkeypatch.setenv("EHA_KERNEL", value)
        assert default_kernel() is python_kernel
    monkeypatch.setenv("EHA_KERNEL", "fortran")
    with pytest.raises(ValueError, match="EHA_KERNEL must be 'python', 'numba' or 'auto'"):
        default_kernel()
