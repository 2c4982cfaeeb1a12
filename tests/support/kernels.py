"""The plant kernel for tests whose subject is not the kernel (the kernels give the same
results bit for bit: tests/test_ckernel.py, tests/test_plant_integrator.py)."""
from __future__ import annotations

from ehaplant.kernel import c_kernel, compiled_kernel, python_kernel


def fast_kernel():
    """The C kernel where it can be had (no start-up cost), else numba, else Python."""
    return c_kernel() or compiled_kernel() or python_kernel


def fast_kernel_name() -> str:
    """:func:`fast_kernel`'s ``EHA_KERNEL`` value, for processes a test starts."""
    return fast_kernel().name
