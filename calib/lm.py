"""Levenberg–Marquardt (MINPACK's ``lmder``, as ``least_squares(method="lm")`` runs it) made
repeatable.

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

MINPACK is called through :func:`scipy.optimize.leastsq`, the same ``lmder`` with the
same arguments as ``least_squares(method="lm")`` passes (``diag = 1 / x_scale``,
``factor = 100``, the Jacobian by rows), so the same iterates bit for bit
(``tests/test_lm.py``), without ``least_squares``' bookkeeping around each evaluation:
on Eq. 14's 8-parameter fits that bookkeeping was most of the time.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import OptimizeResult, leastsq

#: MINPACK's ``info`` → ``least_squares``' ``status`` (> 0: converged; 0: max_nfev reached).
STATUS = {0: -1, 1: 2, 2: 3, 3: 4, 4: 1, 5: 0}


def least_squares_lm(fun, x0, jac, *, x_scale=1.0, guard_in_jac=False, ftol: float = 1e-8,
                     xtol: float = 1e-8, gtol: float = 1e-8, max_nfev: int | None = None):
    """``least_squares(fun, x0, jac, method="lm", ...)`` with the zero guard column.

    Parameters
    ----------
    fun : callable ``x (n,) -> r (m,)``
    x0 : array-like, shape (n,)
    jac : callable ``x (n,) -> J``
        ``J`` of shape (m, n), or (m, n + 1) with a zero last column when
        ``guard_in_jac`` (saves a copy in hot loops).
    x_scale : float or array-like, shape (n,)
    ftol, xtol, gtol, max_nfev :
        As :func:`scipy.optimize.least_squares` (``max_nfev`` default ``100 (n + 1)``).

    Returns
    -------
    scipy.optimize.OptimizeResult
        ``x`` (n,), ``fun`` (m,) at ``x``, ``nfev``, ``njev``, ``status`` and ``success``
        as from ``least_squares``, and MINPACK's ``message``.
    """
    x0 = np.asarray(x0, dtype=float)
    n = x0.size
    r0 = np.asarray(fun(x0))
    m = r0.size
    if not np.all(np.isfinite(r0)):               # least_squares' own checks, its words
        raise ValueError("Residuals are not finite in the initial point.")
    if min(ftol, xtol, gtol) < np.finfo(float).eps:
        raise ValueError("All tolerances must be higher than machine epsilon for method 'lm'.")
    xs = np.asarray(x_scale, dtype=float)
    if not (np.all(np.isfinite(xs)) and np.all(xs > 0)):
        raise ValueError("`x_scale` must be 'jac' or array_like with positive numbers.")
    extra = max(0, n + 1 - m)

    def fun_g(q):
        r = fun(q[:-1])
        return np.concatenate([r, np.zeros(extra)]) if extra else r

    def jac_g(q):
        J = jac(q[:-1])
        if not guard_in_jac:
            J = np.concatenate([J, np.zeros((J.shape[0], 1))], axis=1)
        return np.concatenate([J, np.zeros((extra, n + 1))]) if extra else J

    scale = np.append(np.broadcast_to(xs, (n,)), 1.0)
    x, _, info, message, ier = leastsq(
        fun_g, np.append(x0, 0.0), Dfun=jac_g, full_output=True, ftol=ftol, xtol=xtol,
        gtol=gtol, maxfev=100 * (n + 1) if max_nfev is None else int(max_nfev),
        factor=100.0, diag=1.0 / scale)
    status = STATUS.get(int(ier), -1)
    return OptimizeResult(x=x[:-1], fun=info["fvec"][:m], nfev=int(info["nfev"]),
                          njev=int(info["njev"]), status=status, success=status > 0,
                          message=message)
