"""Levenberg-Marquardt's core, shared by the tuner and the identifier: damped step, accept, damping, stop.

Both least-squares fits of the project minimise a cost ``f`` through its
Gauss-Newton model ``f(x + d) ~ f(x) + g^T d + d^T H d / 2`` (``H`` from the
residuals' Jacobian, ``2 J^T J`` up to the cost's scale): the tuner's
(:mod:`tuning.lm`: the tracking residuals of one training batch, in JAX, one
jitted step that tries a grid of dampings at once) and the identifier's
(:func:`heli_jax.identify.identification.fit`: the shooting residuals of a
log, on the host, the window states eliminated by a Schur complement). What
they share is here, once, for NumPy and JAX values alike:

* :func:`damped`: ``H + lam diag(s)``, Marquardt's scaling ``s`` (the
  diagonal of ``H``, floored by the caller: a coordinate the residuals barely
  see would leave the system singular);
* :func:`solve_free`: the step over the free coordinates only (a gain held at
  a bound, a combination held fixed), 0 on the others;
* :func:`improves`: a trial is taken only if its cost is finite and lower;
* :class:`Damping`: ``lam`` shrinks after an accepted step and grows after a
  rejected one, within ``[low, high]``; a fit with no descent at ``high`` has
  converged (:meth:`Damping.exhausted`);
* :func:`converged`: the relative decrease or the step is below its tolerance
  (the identifier's stop; the tuner runs its fixed number of steps and
  evaluates the held-out set between them instead).

How the Jacobian is formed, how many dampings a step tries and how the
system is solved (dense, or with the window states eliminated) stay with each
fit. ``docs/performance.md`` measures these loops against optimistix's
``LevenbergMarquardt`` on both jobs.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Damping", "damped", "solve_free", "improves", "converged"]


def _xp(x: Any):
    """``jax.numpy`` for JAX values (tracers included), NumPy otherwise."""
    return jnp if isinstance(x, (jax.Array, jax.core.Tracer)) else np


class Damping(NamedTuple):
    """The damping schedule: ``lam`` times ``shrink`` after an accepted step, times ``grow``
    after a rejected one, kept in ``[low, high]``; ``initial`` starts a fit."""

    initial: float
    shrink: float
    grow: float
    low: float
    high: float

    def accepted(self, lam: Any) -> Any:
        """The damping after a step taken at ``lam``."""
        return _xp(lam).clip(lam * self.shrink, self.low, self.high)

    def rejected(self, lam: Any) -> Any:
        """The damping after a step at ``lam`` that did not lower the cost."""
        return _xp(lam).clip(lam * self.grow, self.low, self.high)

    def exhausted(self, lam: Any) -> Any:
        """True once ``lam`` is at the top of its range: no descent left at any damping."""
        return lam >= self.high


def damped(H: Any, lam: Any, scale: Any) -> Any:
    """``H + lam diag(scale)``: the Levenberg-Marquardt matrix with Marquardt's scaling."""
    return H + _xp(H).diag(lam * scale)


def solve_free(A: Any, b: Any, free: Any) -> Any:
    """``A^-1 b`` over the coordinates where ``free`` (a bool vector) holds, 0 elsewhere.

    The other rows and columns of ``A`` are replaced by the identity's, so the
    free coordinates' step is that of the system restricted to them.
    """
    xp = _xp(A)
    both = free[:, None] & free[None, :]
    A = xp.where(both, A, xp.eye(A.shape[0], dtype=A.dtype))
    return xp.where(free, xp.linalg.solve(A, xp.where(free, b, 0.0)), 0.0)


def improves(f_new: Any, f_old: Any) -> Any:
    """Whether a trial's cost ``f_new`` is finite and below ``f_old`` (the accept test)."""
    return _xp(f_new).isfinite(f_new) & (f_new < f_old)


def converged(f_old: float, f_new: float, step: Any, tol: float, step_tol: float) -> bool:
    """After an accepted step: the cost fell by less than ``tol`` of itself, or no
    coordinate moved by more than ``step_tol``."""
    drop = (f_old - f_new) / max(f_old, 1e-300)
    return bool(drop < tol or np.max(np.abs(step)) < step_tol)
