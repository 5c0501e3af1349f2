"""The lecture's first-order system [u, v, zeta], shared by the explicit and reference integrators.

    u' = v
    [M  -A; -A^T  0] [v'; lambda] = [-K u - C v - sum_m K_m zeta_m + f(t);
                                     A^T (2 alpha v + alpha^2 u) - (b'' + 2 alpha b' + alpha^2 b)]
    zeta_m' = -zeta_m / tau_m + v

With A selecting DOFs, the second block is solved by partition: the constrained accelerations
follow the Baumgarte law directly, the free ones from M_ff, and lambda from the constrained rows.
All functions take column stacks, so the Jacobian of this linear system is one batched call.
"""

from __future__ import annotations

import numpy as np

from softmj.core.constraints import ActiveSet
from softmj.core.linsolve import Factorization
from softmj.core.problem import Problem, State
from softmj.errors import SolverError


class FirstOrderSystem:
    """Right-hand side of the first-order system for one body and one active constraint set."""

    def __init__(self, problem: Problem, active: ActiveSet, integrator: str) -> None:
        if not problem.inertia:
            raise SolverError(
                f"integrator {integrator!r} integrates inertia; use 'implicit' for a "
                "quasi-static body"
            )
        body = problem.body
        self.problem, self.active, self.body = problem, active, body
        self.n = body.n_dofs
        self.fixed = np.asarray(active.dofs, np.int64)
        self.free = np.setdiff1d(np.arange(self.n), self.fixed)
        M = body.matrix(body.mass_data)
        self.M_fixed_rows = M[self.fixed].tocsr()
        M_free = M[self.free]
        self.M_free_fixed = M_free[:, self.fixed].tocsr()
        self.mass = Factorization(M_free[:, self.free], f"mass matrix of body {body.name!r}")
        self.K = body.matrix(body.spring_data)
        self.C = body.matrix(body.dashpot_data)
        self.K_modes = [body.matrix(d) for d in body.mode_data]
        self.taus = body.mode_taus
        self.size = self.n * (2 + body.n_modes)

    def unpack(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.n
        return y[:n], y[n : 2 * n], y[2 * n :].reshape(self.body.n_modes, n, *y.shape[1:])

    def pack(self, u: np.ndarray, v: np.ndarray, zeta: np.ndarray) -> np.ndarray:
        return np.concatenate([u, v, zeta.reshape(-1, *u.shape[1:])])

    def forcing(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Load vector f(t) [N] and Baumgarte target b'' + 2 alpha b' + alpha^2 b at t."""
        problem, dim, alpha = self.problem, self.body.dim, self.problem.alpha
        f = problem.applied_force(t) + problem.gravity_force()
        active = self.active
        target = (
            active.target_accelerations(t, dim)
            + 2 * alpha * active.target_velocities(t, dim)
            + alpha**2 * active.targets(t, dim)
        )
        return f, target

    def accelerations(
        self, u: np.ndarray, v: np.ndarray, zeta: np.ndarray, f: np.ndarray, target: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """v' and the multipliers lambda for states stacked as columns (or single vectors)."""
        alpha = self.problem.alpha
        force = -(self.K @ u) - self.C @ v
        for K_m, z in zip(self.K_modes, zeta, strict=True):
            force -= K_m @ z
        force = force + (f if f.ndim == u.ndim else f[:, None])
        a = np.empty_like(u)
        if self.fixed.size:
            tgt = target if target.ndim == u.ndim else target[:, None]
            a[self.fixed] = tgt - 2 * alpha * v[self.fixed] - alpha**2 * u[self.fixed]
            a[self.free] = self.mass.solve(force[self.free] - self.M_free_fixed @ a[self.fixed])
            multipliers = self.M_fixed_rows @ a - force[self.fixed]
        else:
            a[:] = self.mass.solve(force)
            multipliers = np.zeros((0,) + u.shape[1:])
        return a, multipliers

    def state_at(self, t: float, y: np.ndarray, previous: State) -> State:
        """The State for y at time t, one step after `previous` (multipliers evaluated at t)."""
        u, v, zeta = self.unpack(y)
        f, target = self.forcing(t)
        _, multipliers = self.accelerations(u, v, zeta, f, target)
        return State(
            float(t),
            previous.step + 1,
            u.copy(),
            v.copy(),
            (u - previous.u) / (t - previous.t),
            zeta.copy(),
            self.active.split(multipliers),
        )

    def derivative(self, t: float, y: np.ndarray) -> np.ndarray:
        u, v, zeta = self.unpack(y)
        f, target = self.forcing(t)
        a, _ = self.accelerations(u, v, zeta, f, target)
        dzeta = -zeta / self.taus.reshape(-1, *([1] * v.ndim)) + v[None]
        return self.pack(v, a, dzeta)

    def jacobian(self) -> np.ndarray:
        """The constant Jacobian d(y')/dy, dense (size, size); for modest bodies only."""
        identity = np.eye(self.size)
        u, v, zeta = self.unpack(identity)
        zero_f, zero_target = np.zeros(self.n), np.zeros(self.fixed.size)
        a, _ = self.accelerations(u, v, zeta, zero_f, zero_target)
        dzeta = -zeta / self.taus[:, None, None] + v[None]
        return self.pack(v, a, dzeta)
