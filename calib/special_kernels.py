"""scipy.special's error function, callable from numba kernels, bit for bit the ufunc's.

SYNOPSIS::

    from calib.special_kernels import erf, ERF_ONE_AT
    @numba.njit(cache=True)
    def kernel(x, out):
        for i in range(x.size):
            out[i] = erf(x[i])          # == scipy.special.erf(x[i]), every bit

Numba's ``math.erf`` is the C library's, which differs from ``scipy.special.erf`` in the
last bits of about 7 % of arguments; a kernel that replaces a numpy expression with
``special.erf`` in it must call scipy's own. Scipy exports it to C through
``scipy.special.cython_special`` (``double erf(double x, int skip_dispatch)``, the float64
one of its fused specialisations, found by that signature); its address is registered
with LLVM under a fixed symbol name, and kernels call that symbol.
The symbol is resolved when a kernel is linked, so numba's on-disk cache, which holds the
kernel's object code and not the address, stays valid in every process: each one
registers the address again when it imports this module. ``tests/test_rod_radiance.py``
compares the two on 1.2·10⁶ arguments.
"""

from __future__ import annotations

import llvmlite.binding as llvm
import numba
import numpy as np
from numba import types
from numba.extending import get_cython_function_address
from scipy import special

_SYMBOL = "linescan_scipy_special_erf"
#: The C signature of the function taken (Cython's ``cpdef``: a ``skip_dispatch`` flag).
_SIGNATURE = b"double (double, int __pyx_skip_dispatch)"


def _cython_special_address(name: str) -> int:
    # the address of cython_special's float64 ``name``: the fused specialisation whose
    # capsule carries _SIGNATURE (its number is the fused type's order: checked, not assumed)
    import ctypes
    import re

    import scipy.special.cython_special as cs
    capsule_name = ctypes.PYFUNCTYPE(ctypes.c_char_p, ctypes.py_object)(
        ("PyCapsule_GetName", ctypes.pythonapi))
    for key, capsule in cs.__pyx_capi__.items():
        if re.fullmatch(rf"(__pyx_fuse_\d+)?{name}", key) and capsule_name(capsule) == _SIGNATURE:
            return get_cython_function_address("scipy.special.cython_special", key)
    raise ImportError(f"scipy.special.cython_special exports no float64 {name}: "
                      f"calib.special_kernels needs it")


llvm.add_symbol(_SYMBOL, _cython_special_address("erf"))
_scipy_erf = types.ExternalFunction(_SYMBOL, types.float64(types.float64, types.intc))

#: From here on, in |x|, scipy's erf is exactly ±1: erfc(6) = 2.2e-17 is below half an
#: ulp of 1 (2^-54 = 5.6e-17), so ``1 - erfc(x)`` rounds to 1 (scipy computes it so for
#: |x| > 1; the first argument that gives 1 is 5.92). A kernel may skip the call there.
#: Checked at import, so that another scipy cannot make the skip wrong (inf: never skip).
ERF_ONE_AT = 6.0 if (special.erf(np.array([6.0, -6.0])) == [1.0, -1.0]).all() else np.inf


@numba.njit(cache=True, inline="always")
def erf(x):
    """``scipy.special.erf(x)`` of a float64 scalar, the same bits (module docstring)."""
    return _scipy_erf(x, 0)
