"""A small bounded Levenberg–Marquardt solver for the refinement's few dozen parameters.

``scipy.optimize.least_squares`` (trust-region reflective, exact) takes an SVD of the whole
Jacobian, thousands of rows by fifty, at every iteration; here each step solves the 50×50
normal equations, so a step costs little beyond the residuals and their Jacobian. Bounds
are kept by projection: a variable on a bound whose gradient pushes it outwards is held
there for the step (the step is solved over the others), and every trial is clipped.
The solver advances on demand (:meth:`BoundedLM.run`), so several starts can be raced: a
few evaluations each, then only the best carried on.
"""

from __future__ import annotations

import numpy as np


class BoundedLM:
    """Minimise ½‖r(x)‖² within [lower, upper]: ``fun(x)`` returns the residuals (R,) and
    their Jacobian (R, n), or a function that makes it: it is called only for the steps
    taken, so a rejected trial and the final point cost their residuals alone.
    ``x_scale``: each variable's typical size (steps are measured in it). It stops when an
    accepted step lowers the cost by less than ``ftol`` of it, or when no step lowers it.
    ``x``, ``cost`` and ``nfev`` (evaluations so far) are the state; the first evaluation
    is made on construction."""

    def __init__(self, fun, x0, lower, upper, x_scale, ftol: float = 1e-3, damping: float = 1e-2):
        self.fun, self.ftol, self.lam = fun, ftol, damping
        self.lower, self.upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        self.scale = np.asarray(x_scale, dtype=float)
        self.x = np.clip(np.asarray(x0, dtype=float), self.lower, self.upper)
        self.r, self.jac = fun(self.x)
        self.cost, self.nfev, self.done = 0.5 * float(self.r @ self.r), 1, False
        self._system = None

    def run(self, max_nfev: int) -> BoundedLM:
        """Advance until ``max_nfev`` evaluations in all, or convergence."""
        while not self.done and self.nfev < max_nfev:
            if self._system is None:
                self._system = self._normal_equations()
                if self._system is None:
                    self.done = True
                    break
            free, hf, gf, diag = self._system
            try:
                step = np.linalg.solve(hf + self.lam * np.diag(diag), -gf)
            except np.linalg.LinAlgError:
                self.lam *= 10.0
                continue
            trial = self.x.copy()
            trial[free] += step * self.scale[free]
            trial = np.clip(trial, self.lower, self.upper)
            r, jac = self.fun(trial)
            self.nfev += 1
            cost = 0.5 * float(r @ r)
            if cost < self.cost:
                drop = self.cost - cost
                self.x, self.r, self.jac, self.cost = trial, r, jac, cost
                self.lam = max(self.lam / 3.0, 1e-7)
                self._system = None
                if drop < self.ftol * cost:
                    self.done = True
            else:
                self.lam *= 4.0
                if self.lam > 1e10:
                    self.done = True  # no step lowers the cost: a minimum to the solver's eye
        return self

    def _normal_equations(self):
        if callable(self.jac):
            self.jac = self.jac()
        # the variables in units of x_scale: J·S, with S diagonal, applied to JᵀJ and Jᵀr
        # rather than to the thousands of rows of J
        g = (self.jac.T @ self.r) * self.scale
        held = ((self.x <= self.lower) & (g > 0)) | ((self.x >= self.upper) & (g < 0))
        free = ~held
        if not free.any():
            return None
        h = (self.jac.T @ self.jac) * np.outer(self.scale, self.scale)
        hf = h[np.ix_(free, free)]
        return free, hf, g[free], np.maximum(np.diag(hf), 1e-12)


def solve_bounded(fun, x0, lower, upper, x_scale, max_nfev: int = 15, ftol: float = 1e-3, damping: float = 1e-2):
    """:class:`BoundedLM` run to ``max_nfev`` evaluations: (x, cost, evaluations)."""
    lm = BoundedLM(fun, x0, lower, upper, x_scale, ftol, damping).run(max_nfev)
    return lm.x, lm.cost, lm.nfev
