"""The plant kernel compiled from C (ehaplant/ckernel.c): the Python kernel's results bit for
bit through both bindings (the extension module and ctypes), loaded from the FMU's prebuilt
library where it runs, and the default kernel."""
from __future__ import annotations

import copy
import math
import os
import pickle
import random
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from controllers import FLFC
from ehaplant import Plant, ckernel
from ehaplant.kernel import c_kernel, python_kernel
from ehaplant.params import EhaParams

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", params=["extension", "ctypes"])
def ck(request):
    k = c_kernel()
    if k is None:
        pytest.skip("no C compiler: the C kernel cannot be built here")
    if request.param == "ctypes":
        return ckernel.ctypes_kernel()
    if k.binding != "extension":
        pytest.skip("no Python headers here: the C kernel runs through ctypes only")
    return k


def test_the_extension_module_is_the_default_binding_where_pythons_headers_are():
    k = c_kernel()
    if k is None:
        pytest.skip("no C compiler: the C kernel cannot be built here")
    assert k.binding == ("extension" if ckernel.python_flags() else "ctypes")
    assert ckernel.ctypes_kernel().binding == "ctypes"


def test_the_extension_refuses_constants_it_did_not_pack():
    k = c_kernel()
    if k is None or k.binding != "extension":
        pytest.skip("the C kernel's extension module cannot be built here")
    P = EhaParams().kernel()
    with pytest.raises(TypeError, match="gammas: P must come from this kernel's pack"):
        k.gammas(0.0, 0.0, 1e6, 1e6, tuple(P))
    with pytest.raises(TypeError, match=r"gammas\(\) takes 5 arguments \(4 given\)"):
        k.gammas(0.0, 0.0, 1e6, k.pack(P))
    with pytest.raises(TypeError):
        k.gammas("x", 0.0, 1e6, 1e6, k.pack(P))


def test_every_function_is_the_python_kernels_bit_for_bit(ck):
    """Random points over and beyond the operating range: vacuum and relief pressures (the
    entrained air's modulus, the relief valve), both end stops, pump saturation."""
    P = EhaParams().kernel()
    Pc, Pp = ck.pack(P), python_kernel.pack(P)
    rnd = random.Random(7)
    hs = EhaParams().stroke / 2
    for _ in range(2000):
        x = rnd.uniform(-1.2 * hs, 1.2 * hs)
        v = rnd.uniform(-0.4, 0.4)
        p1, p2 = rnd.uniform(-1.2e5, 3.5e7), rnd.uniform(-1.2e5, 3.5e7)
        w, d = rnd.uniform(-500.0, 500.0), rnd.uniform(-1e4, 1e4)
        for f, args in (("rhs", (x, v, p1, p2, w, d)), ("jac", (x, v, p1, p2, w, d)),
                        ("gammas", (x, v, p1, p2)), ("bulk_modulus", (p1,)), ("friction", (v,)),
                        ("pocv", (p1, p2)), ("relief", (p1,)), ("end_stop", (x, v)),
                        ("rodas_step", (x, v, p1, p2, w, d, 1e-4))):
            assert tuple(getattr(ck, f)(*args, Pc)) == tuple(getattr(python_kernel, f)(*args, Pp)), \
                (f, args)
        if rnd.random() < 0.05:             # the integrator over one sample, as the LFC calls it
            scale = (1e-3, 1e-3, 1e5, 1e5)
            ac, ap = ck.pack([1e-6 * c for c in scale]), python_kernel.pack([1e-6 * c for c in scale])
            args = (x, v, abs(p1), abs(p2), w, d, 1e-3, 1e-4, 1e-3, 1e-6)
            assert ck.advance(*args, ac, Pc) == python_kernel.advance(*args, ap, Pp), args


def test_a_plant_run_is_the_python_kernels_bit_for_bit(ck):
    """Reversals, load steps up to the relief valve's range and back: every step's outputs,
    the integrator's step counts."""
    runs = {}
    for kernel in (ck, python_kernel):
        plant = Plant(kernel=kernel)
        plant.set_tolerance(1e-8)
        rows = []
        for k in range(3000):
            t = k * 1e-3
            load = (0.0, 3e3, -3e3)[(k // 1000) % 3]
            rows.append(plant.step_outputs(t, 1e-3, 200.0 * math.sin(8 * math.pi * t), load))
        runs[kernel.name] = rows, plant.steps_accepted, plant.steps_rejected
    assert runs["c"] == runs["python"]
    assert runs["c"][2] > 0                       # the error control rejected steps too


@pytest.fixture(scope="module")
def default_c():
    k = c_kernel()
    if k is None:
        pytest.skip("no C compiler: the C kernel cannot be built here")
    return k


def test_plant_and_lfc_on_the_c_kernel_survive_pickle_and_deepcopy(default_c, monkeypatch):
    """Restored copies go on on the C kernel exactly as the Python kernel's run does."""
    u = (0.001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1e6, 1e6)

    def run(kernel_name, restore):
        monkeypatch.setenv("EHA_KERNEL", kernel_name)
        plant, ctl = Plant(), FLFC()
        out = []
        for k in range(60):
            if k == 30:
                plant, ctl = restore(plant), restore(ctl)
                assert plant.kernel.name == ctl._kernel_name == kernel_name
            t = k * 1e-3
            out.append((plant.step_outputs(t, 1e-3, 30.0, 0.0), ctl.step(t, 1e-3, *u),
                        ctl.outputs()))
        return out

    reference = run("python", lambda obj: obj)
    assert run("c", lambda obj: pickle.loads(pickle.dumps(obj))) == reference
    assert run("c", copy.deepcopy) == reference


def test_an_fmu_carries_the_c_kernel_and_needs_no_compiler(project_fmu_dir, tmp_path):
    """The FMU's own ehaplant (its resources, as a foreign host imports it) loads the prebuilt
    library with no C compiler on PATH and an empty cache folder, as the extension module
    where it was built with Python's headers."""
    fmu = project_fmu_dir / "EhaPlant.fmu"
    with zipfile.ZipFile(fmu) as z:
        if "resources/ehaplant/_ckernel.so" not in z.namelist():
            pytest.skip("this FMU was built without a C compiler")
        z.extractall(tmp_path / "fmu")
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from ehaplant import ckernel, kernel;"
            "k = kernel.default_kernel(); print(k.name, ckernel.__file__, k.library._name, k.binding)")
    env = {"PATH": str(tmp_path / "nothing"), "XDG_CACHE_HOME": str(tmp_path / "cache"),
           "HOME": str(tmp_path)}
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "fmu" / "resources")],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    name, module, library, binding = r.stdout.split()
    assert name == "c" and module.startswith(str(tmp_path / "fmu"))
    assert binding == ("extension" if ckernel.python_flags() else "ctypes")
    assert library == str(tmp_path / "fmu" / "resources" / "ehaplant" / "_ckernel.so")
    assert not (tmp_path / "cache").exists()     # nothing compiled
