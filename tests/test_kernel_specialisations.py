"""Each numba kernel compiles one specialisation, whether its caller's arrays are writable or
not (calib.numba_cache.readonly): on a fresh clone a second one cost ~5 s of compile for the
triangulation kernel alone."""

import numpy as np
import pandas as pd
from numba.core.registry import CPUDispatcher

from calib import lens, projection, refine, triangulate
from calib.projection import project
from calib.triangulate import triangulate as tri
from experiments import rendered


def _variants(a):
    # the same values as a writable array, a read-only copy, a pandas column, a broadcast
    a = np.asarray(a, dtype=float)
    ro = a.copy()
    ro.flags.writeable = False
    return [a.copy(), ro, pd.Series(a).to_numpy(), np.broadcast_to(a, a.shape)]


def test_one_specialisation_per_kernel():
    c1, c2 = rendered.load_rig(None).cameras
    coeffs = lens.eq7_coeffs(c1.k)
    for i, arr in enumerate(_variants([c1.u0_px, c1.u0_px + 10.0])):
        tri(c1, c2, arr, arr, on_invalid="nan")
        project(c1, arr, arr + 1000.0)
        project(c1, arr, arr + 1000.0, lens_coeffs=_variants(coeffs)[i])
        lens.undistort(c1, arr, coeffs)
        lens.invert(coeffs, arr * 0.0)
        refine.residual_jacobian(_variants(c1.to_vector())[i], c1.sign, arr, arr + 1000.0, arr)
    kernels = {f"{m.__name__}.{k}": v for m in (triangulate, projection, lens)
               for k, v in vars(m).items() if isinstance(v, CPUDispatcher) and v.signatures}
    assert len(kernels) >= 6        # triangulation, both projections, inversion, Eq. 14's two
    for name, kernel in kernels.items():
        assert len(kernel.signatures) == 1, (name, kernel.signatures)
