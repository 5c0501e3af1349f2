"""Exact reference: the matrix exponential of the lecture's linear first-order system.

For one constraint set the system [u, v, zeta]' = A y + G c(t) is linear and time-invariant,
with inputs c(t) = [loads f(t); Baumgarte targets b'' + 2 alpha b' + alpha^2 b]. When c is
linear over each step (piecewise-linear paths with kinks on step boundaries, constant or
ramped loads), the exact step map is

    y_{n+1} = Phi y_n + Gamma_0 c_n + Gamma_1 c'_n,

with Phi = exp(A h), Gamma_0 = int_0^h exp(A (h - s)) ds G and Gamma_1 = int_0^h exp(A (h - s))
s ds G, all read off one exponential of the block matrix [[A h, G h, 0], [0, 0, I], [0, 0, 0]]
(Van Loan's method). So this is not an approximation at all, only round-off: the yardstick for
the accuracy tables. Dense, so for modest bodies only (a few hundred DOFs).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from softmj.core.integrators.firstorder import FirstOrderSystem
from softmj.core.problem import Problem, State

#: Inputs are sampled this fraction of a step inside it, so kinks on step ends are seen from
#: the side of the step that owns them.
INSIDE = 1e-9


class Exponential:
    """Exact stepping of the linear system by matrix exponentials (see the module docstring)."""

    name = "exponential"

    def integrate(self, problem: Problem, state: State, times: np.ndarray) -> list[State]:
        """States at `times` (> state.t, one constraint set, uniform spacing)."""
        dt = float(times[0] - state.t)
        active = problem.constraints.active(state.t, tol=1e-9 * dt)
        system = FirstOrderSystem(problem, active, self.name)
        A, G = system.jacobian(), self._input_matrix(system)
        n, k = A.shape[0], G.shape[1]
        block = np.zeros((n + 2 * k, n + 2 * k))
        block[:n, :n] = A * dt
        block[:n, n : n + k] = G * dt
        block[n : n + k, n + k :] = np.eye(k)
        exponential = expm(block)
        Phi = exponential[:n, :n]
        Gamma0 = exponential[:n, n : n + k]
        Gamma1 = exponential[:n, n + k :] * dt  # the block holds int ... (s/h) ds G
        y = system.pack(state.u, state.v, state.zeta)
        states, previous = [], state
        for t1 in times:
            t0 = previous.t
            c_start = self._inputs(system, t0 + INSIDE * dt)
            c_end = self._inputs(system, t1 - INSIDE * dt)
            slope = (c_end - c_start) / (dt * (1 - 2 * INSIDE))
            c0 = c_start - INSIDE * dt * slope
            y = Phi @ y + Gamma0 @ c0 + Gamma1 @ slope
            previous = system.state_at(float(t1), y, previous)
            states.append(previous)
        return states

    @staticmethod
    def _inputs(system: FirstOrderSystem, t: float) -> np.ndarray:
        f, target = system.forcing(t)
        return np.concatenate([f, target])

    @staticmethod
    def _input_matrix(system: FirstOrderSystem) -> np.ndarray:
        """G = d(y')/dc: the response of the derivative to unit loads and unit targets."""
        n, k = system.n, system.fixed.size
        inputs = np.eye(n + k)
        zeros = np.zeros((n, n + k))
        a, _ = system.accelerations(
            zeros, zeros, np.zeros((system.body.n_modes, n, n + k)), inputs[:n], inputs[n:]
        )
        return system.pack(zeros, a, np.zeros((system.body.n_modes, n, n + k)))

    def step(self, problem: Problem, state: State, dt: float, with_energy: bool = False):
        return self.integrate(problem, state, np.array([state.t + dt]))[0], None
