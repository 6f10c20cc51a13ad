"""Levenberg–Marquardt (``scipy.optimize.least_squares(method="lm")``) made repeatable.

SYNOPSIS::

    from calib.lm import least_squares_lm
    res = least_squares_lm(fun, x0, jac, x_scale=..., max_nfev=200, ftol=1e-15)

SciPy's C MINPACK (``qrfac``, seen in scipy 1.17.1) recomputes a pivoted column's
norm over one element too many; for the last column that element lies past the
Jacobian's buffer, in uninitialised heap memory. When a column norm collapses
(ill-conditioned fits, as Eq. 14 often is) the step, and the optimum's last
bits, then depend on the process: its environment size, earlier allocations
(found with valgrind and ``MALLOC_PERTURB_``). The guard: one extra parameter
that the residuals ignore, whose Jacobian column is zero. A zero column is
pivoted last and its norm never recomputed, and the stray element read for the
column before it is that zero column's first entry. Its gradient is zero, so LM
never moves it. With fewer residuals than unknowns, zero residuals are appended
(they change no sum).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares


def least_squares_lm(fun, x0, jac, *, x_scale=1.0, guard_in_jac=False, **kwargs):
    """``least_squares(fun, x0, jac, method="lm", ...)`` with the zero guard column.

    Parameters
    ----------
    fun : callable ``x (n,) -> r (m,)``
    x0 : array-like, shape (n,)
    jac : callable ``x (n,) -> J``
        ``J`` of shape (m, n), or (m, n + 1) with a zero last column when
        ``guard_in_jac`` (saves a copy in hot loops).
    x_scale : float or array-like, shape (n,)
    **kwargs
        Passed to :func:`scipy.optimize.least_squares` (tolerances, ``max_nfev``).

    Returns
    -------
    scipy.optimize.OptimizeResult
        As from ``least_squares``, with ``x``, ``fun`` and ``jac`` cut back to
        the caller's ``n`` parameters and ``m`` residuals.
    """
    x0 = np.asarray(x0, dtype=float)
    n = x0.size
    r0 = np.asarray(fun(x0))
    m = r0.size
    extra = max(0, n + 1 - m)

    def fun_g(q):
        r = fun(q[:-1])
        return np.concatenate([r, np.zeros(extra)]) if extra else r

    def jac_g(q):
        J = jac(q[:-1])
        if not guard_in_jac:
            J = np.concatenate([J, np.zeros((J.shape[0], 1))], axis=1)
        return np.concatenate([J, np.zeros((extra, n + 1))]) if extra else J

    scale = np.append(np.broadcast_to(np.asarray(x_scale, dtype=float), (n,)), 1.0)
    res = least_squares(fun_g, np.append(x0, 0.0), jac=jac_g, method="lm", x_scale=scale,
                        **kwargs)
    res.x = res.x[:-1]
    res.fun = res.fun[:m]
    res.jac = res.jac[:m, :-1]
    return res
