"""A small bounded Levenberg–Marquardt solver for the refinement's few dozen parameters.

``scipy.optimize.least_squares`` (trust-region reflective, exact) takes an SVD of the whole
Jacobian, thousands of rows by fifty, at every iteration; here each step solves the 50×50
normal equations, so a step costs little beyond the residuals and their Jacobian. Bounds
are kept by projection: a variable on a bound whose gradient pushes it outwards is held
there for the step (the step is solved over the others), and every trial is clipped.
"""

from __future__ import annotations

import numpy as np


def solve_bounded(fun, x0, lower, upper, x_scale, max_nfev: int = 15, ftol: float = 1e-3, damping: float = 1e-2):
    """Minimise ½‖r(x)‖² within [lower, upper]: ``fun(x)`` returns the residuals (R,) and
    their Jacobian (R, n). ``x_scale``: each variable's typical size (steps are measured in
    it). Stops after ``max_nfev`` evaluations, or when an accepted step lowers the cost by
    less than ``ftol`` of it. Returns (x, cost, number of evaluations)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    scale = np.asarray(x_scale, dtype=float)
    x = np.clip(np.asarray(x0, dtype=float), lower, upper)
    r, jac = fun(x)
    cost, nfev, lam = 0.5 * float(r @ r), 1, damping
    while nfev < max_nfev:
        js = jac * scale  # the variables in units of x_scale
        g = js.T @ r
        h = js.T @ js
        held = ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))
        free = ~held
        if not free.any():
            break
        hf, gf = h[np.ix_(free, free)], g[free]
        diag = np.maximum(np.diag(hf), 1e-12)
        improved = False
        while nfev < max_nfev:
            try:
                step = np.linalg.solve(hf + lam * np.diag(diag), -gf)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            trial = x.copy()
            trial[free] += step * scale[free]
            trial = np.clip(trial, lower, upper)
            r_new, jac_new = fun(trial)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if cost_new < cost:
                improved = True
                drop = cost - cost_new
                x, r, jac, cost = trial, r_new, jac_new, cost_new
                lam = max(lam / 3.0, 1e-7)
                break
            lam *= 4.0
        if not improved or drop < ftol * cost:
            break
    return x, cost, nfev
