"""Reference integrator: scipy's stiff solvers (Radau or BDF) on the full first-order system.

This is how the lecture's programs integrate (a stiff ODE solver with alpha = 1e6). It runs one
`solve_ivp` call over every stretch of steps with an unchanged constraint set, with the exact
constant Jacobian, and reports the state at each step time. It is slow and meant for modest
bodies: it is the yardstick the other integrators are measured against.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from softmj.core.integrators.firstorder import FirstOrderSystem
from softmj.core.problem import Problem, State
from softmj.errors import SolverError


class Reference:
    """solve_ivp(method) with tolerances rtol, atol on [u, v, zeta]."""

    def __init__(self, method: str = "Radau", rtol: float = 1e-8, atol: float = 1e-12) -> None:
        if method not in ("Radau", "BDF"):
            raise SolverError(f"reference method must be 'Radau' or 'BDF', got {method!r}")
        self.method, self.rtol, self.atol = method, rtol, atol
        self.name = method.lower()

    def integrate(self, problem: Problem, state: State, times: np.ndarray) -> list[State]:
        """States at `times` (> state.t, one constraint set throughout)."""
        active = problem.constraints.active(state.t, tol=1e-9 * (times[0] - state.t))
        system = FirstOrderSystem(problem, active, self.name)
        jacobian = system.jacobian()
        y0 = system.pack(state.u, state.v, state.zeta)
        solution = solve_ivp(
            system.derivative,
            (state.t, float(times[-1])),
            y0,
            method=self.method,
            t_eval=times,
            rtol=self.rtol,
            atol=self.atol,
            jac=jacobian,
        )
        if not solution.success:
            raise SolverError(
                f"{self.method} failed on body {problem.body.name!r}: {solution.message}"
            )
        states, previous = [], state
        for index, t in enumerate(solution.t):
            previous = system.state_at(t, solution.y[:, index], previous)
            states.append(previous)
        return states

    def step(self, problem: Problem, state: State, dt: float, with_energy: bool = False):
        return self.integrate(problem, state, np.array([state.t + dt]))[0], None
