"""Explicit integrators of the first-order system: symplectic Euler and classical RK4.

They exist to show what accuracy costs: both are conditionally stable (the step must resolve
the stiffest spring, the shortest relaxation time and 1/alpha), and their error falls with dt
at order 1 and 4. Neither refactorizes anything but the mass matrix.
"""

from __future__ import annotations

from softmj.core.constraints import ActiveSet
from softmj.core.integrators.firstorder import FirstOrderSystem
from softmj.core.problem import Problem, State


class _Explicit:
    name = "explicit"

    def __init__(self) -> None:
        self._system: FirstOrderSystem | None = None
        self._key: tuple | None = None

    def system(self, problem: Problem, active: ActiveSet) -> FirstOrderSystem:
        key = (active.key, problem.serial)
        if self._system is None or self._key != key:
            self._system = FirstOrderSystem(problem, active, self.name)
            self._key = key
        return self._system


class SymplecticEuler(_Explicit):
    """v_{n+1} = v_n + h a(u_n, v_n, zeta_n); u_{n+1} = u_n + h v_{n+1}; zeta likewise. Order 1."""

    name = "symplectic_euler"

    def step(self, problem: Problem, state: State, dt: float, with_energy: bool = False):
        active = problem.constraints.active(state.t, tol=1e-9 * dt)
        system = self.system(problem, active)
        f, target = system.forcing(state.t)
        a, _ = system.accelerations(state.u, state.v, state.zeta, f, target)
        v1 = state.v + dt * a
        u1 = state.u + dt * v1
        zeta1 = state.zeta + dt * (-state.zeta / system.taus[:, None] + v1[None])
        return system.state_at(state.t + dt, system.pack(u1, v1, zeta1), state), None


class RK4(_Explicit):
    """The classical fourth-order Runge-Kutta method on [u, v, zeta]."""

    name = "rk4"

    def step(self, problem: Problem, state: State, dt: float, with_energy: bool = False):
        active = problem.constraints.active(state.t, tol=1e-9 * dt)
        system = self.system(problem, active)
        y, t = system.pack(state.u, state.v, state.zeta), state.t
        k1 = system.derivative(t, y)
        k2 = system.derivative(t + dt / 2, y + dt / 2 * k1)
        k3 = system.derivative(t + dt / 2, y + dt / 2 * k2)
        k4 = system.derivative(t + dt, y + dt * k3)
        y1 = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return system.state_at(t + dt, y1, state), None
