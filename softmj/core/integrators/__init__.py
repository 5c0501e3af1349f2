"""Integrators behind one interface: `step(problem, state, dt, with_energy) -> (State, energy)`.

`make_integrator(name)` builds one by name; `INTEGRATORS` lists the names.
"""

from __future__ import annotations

from collections.abc import Callable

from softmj.core.integrators.explicit import RK4, SymplecticEuler
from softmj.core.integrators.exponential import Exponential
from softmj.core.integrators.implicit import Implicit
from softmj.core.integrators.reference import Reference
from softmj.errors import SolverError

Integrator = Implicit | SymplecticEuler | RK4 | Reference | Exponential

#: Integrators that advance a whole stretch of steps with one constraint set at once.
SEGMENT_INTEGRATORS = (Reference, Exponential)

INTEGRATORS: dict[str, Callable[[], Integrator]] = {
    "implicit": Implicit,
    "trapezoid": lambda: Implicit(theta=0.5),
    "symplectic_euler": SymplecticEuler,
    "rk4": RK4,
    "radau": lambda: Reference("Radau"),
    "bdf": lambda: Reference("BDF"),
    "exponential": Exponential,
}


def make_integrator(spec: str | Integrator) -> Integrator:
    """An integrator from its name (see INTEGRATORS) or the instance itself."""
    if isinstance(spec, Implicit | SymplecticEuler | RK4 | Reference | Exponential):
        return spec
    if spec not in INTEGRATORS:
        raise SolverError(f"unknown integrator {spec!r}; valid: {sorted(INTEGRATORS)}")
    return INTEGRATORS[spec]()


__all__ = [
    "INTEGRATORS",
    "RK4",
    "Implicit",
    "Integrator",
    "Reference",
    "SymplecticEuler",
    "make_integrator",
]
