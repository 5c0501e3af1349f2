"""Stepping one body: the user-facing driver around a Problem, a State and an integrator.

    sim = Simulation(body, dt=1e-3)
    sim.fix("base", mesh.nodes_in_box(...))
    sim.prescribe("push", nodes, ([0, 1, 2], [0, -0.08, -0.08]), components=(1,), end=2.0)
    sim.add_pressure("top", 2e3, nodes=mesh.nodes_in_box(...), schedule=([0, 1], [0, 1]))
    records = sim.run(until=7.0)

Surface loads become consistent nodal loads (`softmj.core.surface_loads`); `set_initial`
gives a start displacement and velocity, `equilibrium` the relaxed static balance
(`softmj.core.statics`).

An implicit integrator's steps keep a `WorkLedger` (`ledger`: the work done on the body, for
the always-on energy check of `softmj.monitors`); `energy=True` keeps the full account too.

Every step is checked for divergence (non-finite or runaway state), which raises a
`DivergenceError` naming the body, the step and the quantity.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from softmj.core import corotation_compiled, outputs, surface_loads
from softmj.core.body import Body
from softmj.core.constraints import Constraint, ConstraintSet
from softmj.core.energy import EnergyAccount, WorkLedger
from softmj.core.integrators import (
    SEGMENT_INTEGRATORS,
    Implicit,
    Integrator,
    make_integrator,
)
from softmj.core.integrators.context import ContactCallback
from softmj.core.problem import DEFAULT_ALPHA, Problem, State
from softmj.core.statics import StaticSolution, solve_static
from softmj.core.validate import finite_array, largest_magnitude, positive
from softmj.errors import DivergenceError, SolverError

if TYPE_CHECKING:
    import pandas as pd  # type: ignore[import-untyped]
    import pyarrow as pa  # type: ignore[import-untyped]

#: A displacement larger than this many body sizes counts as divergence.
RUNAWAY_SIZES = 1e3

#: Derived per-element outputs a run can record, each a function of (body, state).
DERIVED: dict[str, Callable[[Body, State], object]] = {
    "strain": lambda body, state: outputs.element_strain(body, state.u),
    "stress": outputs.element_stress,
    "branch_stress": outputs.branch_stresses,
    "von_mises": outputs.von_mises,
}
RECORDABLE = ("u", "v", "zeta", "multipliers", *DERIVED)


@dataclass
class Records:
    """What a run recorded: times [s], fields per recorded step, energy totals per step [J]."""

    t: list[float] = field(default_factory=list)
    fields: dict[str, list] = field(default_factory=dict)
    energy: list[dict[str, float]] = field(default_factory=list)

    def array(self, name: str) -> np.ndarray:
        """A recorded field stacked over steps, shape (n_records, ...)."""
        if name not in self.fields:
            raise KeyError(f"field {name!r} was not recorded; recorded: {sorted(self.fields)}")
        return np.array(self.fields[name])

    def to_table(self) -> pa.Table:
        """The records as a pyarrow Table, a row per record, units in the column names
        (`softmj.core.records_table`)."""
        from softmj.core.records_table import records_table

        return records_table(self)

    def to_pandas(self) -> pd.DataFrame:
        """`to_table()` as a pandas DataFrame; ImportError if pandas is not installed."""
        try:
            import pandas  # noqa: F401 - only to say what is missing
        except ImportError:
            raise ImportError(
                "Records.to_pandas needs pandas, which is not installed; Records.to_table() "
                "gives the same as a pyarrow Table"
            ) from None
        return self.to_table().to_pandas()


class Simulation:
    """One soft body, its constraints and loads, advanced by an integrator at a fixed dt."""

    def __init__(
        self,
        body: Body,
        *,
        dt: float,
        integrator: str | Integrator = "implicit",
        gravity: Sequence[float] | None = None,
        inertia: bool = True,
        alpha: float = DEFAULT_ALPHA,
        energy: bool = False,
    ) -> None:
        self.dt = positive(dt, "dt", SolverError)
        self.problem = Problem(
            body,
            ConstraintSet(body.mesh.n_nodes, body.dim),
            gravity=None if gravity is None else np.asarray(gravity, float),
            inertia=inertia,
            alpha=alpha,
        )
        self.integrator = make_integrator(integrator)
        if body.kinematics == "corotational" and not isinstance(self.integrator, Implicit):
            raise SolverError(
                f"body {body.name!r}: corotational kinematics needs an implicit integrator "
                f"('implicit' or 'trapezoid'), not {self.integrator.name!r}"
            )
        if body.kinematics == "corotational" and body.volumetric != "standard":
            if self.integrator.rotations == "newton":
                raise SolverError(
                    f"body {body.name!r}: rotations = 'newton' has no tangent for volumetric = "
                    f"{body.volumetric!r} (`softmj.core.corotation_volumetric`); use 'lagged' "
                    "or 'settled'"
                )
        if energy and not isinstance(self.integrator, Implicit):
            raise SolverError(
                f"the energy account is exact for the implicit integrators only, not "
                f"{self.integrator.name!r}"
            )
        self.state = State.rest(body)
        self.account = EnergyAccount.start(self.problem, self.state) if energy else None
        self.ledger: WorkLedger | None = None
        self._start_ledger()
        extent = np.ptp(body.mesh.points, axis=0).max()
        self._runaway = RUNAWAY_SIZES * float(extent)

    def _start_ledger(self) -> None:
        """A new work ledger from the state now (an implicit integrator's steps report work)."""
        if isinstance(self.integrator, Implicit):
            self.ledger = WorkLedger.start(self.problem, self.state)

    @property
    def body(self) -> Body:
        return self.problem.body

    @property
    def runaway(self) -> float:
        """The displacement [m] past which the body counts as running away (diverged)."""
        return self._runaway

    def inverted_count(self) -> int:
        """How many of the body's elements are inverted or flat now (det F <= 0; one
        compiled pass, `softmj.core.corotation_compiled.inverted_count`)."""
        corotation = self.body.corotation
        return int(
            corotation_compiled.inverted_count(
                corotation.rest, corotation.dofs, corotation.gradients, self.state.u
            )
        )

    # Constraints and loads -------------------------------------------------------------------

    def add_constraint(self, name: str, constraint: Constraint) -> None:
        self.problem.constraints.add(name, constraint)

    def fix(
        self,
        name: str,
        nodes: object,
        components: Sequence[int] | None = None,
        start: float = -np.inf,
        end: float = np.inf,
    ) -> None:
        """Hold components of nodes at their rest position over [start, end)."""
        self.add_constraint(
            name, Constraint(nodes=nodes, components=components, start=start, end=end)
        )

    def prescribe(
        self,
        name: str,
        nodes: object,
        path: object,
        components: Sequence[int] | None = None,
        start: float = -np.inf,
        end: float = np.inf,
    ) -> None:
        """Drive components of nodes along a displacement path [m] over [start, end)."""
        self.add_constraint(
            name,
            Constraint(nodes=nodes, components=components, path=path, start=start, end=end),
        )

    def release(self, name: str) -> Constraint:
        """Remove a constraint now (its nodes are free from the next step on)."""
        return self.problem.constraints.remove(name)

    def add_load(self, name: str, nodes: object, force: object) -> None:
        """A nodal force [N]: constant (k, dim) array or callable of time."""
        self.problem.add_load(name, np.asarray(nodes), force)

    def add_traction(
        self,
        name: str,
        traction: object,
        *,
        nodes: object = None,
        facets: object = None,
        schedule: object = None,
    ) -> None:
        """A traction [Pa] ((dim,), or (k, dim) per facet) on the boundary facets whose nodes
        all lie in `nodes`, or on the given `facets`, as consistent nodal loads on the rest
        shape; `schedule` (times, factors), a `Schedule` or a callable of time scales it.
        Replaces a load of the same name."""
        chosen = self._facets(name, nodes, facets)
        tractions = finite_array(traction, f"load {name!r} traction", SolverError)
        if tractions.shape not in ((self.body.dim,), (len(chosen), self.body.dim)):
            raise SolverError(
                f"load {name!r} traction must have shape ({self.body.dim},) or "
                f"({len(chosen)}, {self.body.dim}) for its {len(chosen)} facets, "
                f"got {tractions.shape}"
            )
        self._surface_load(name, chosen, tractions, schedule)

    def add_pressure(
        self,
        name: str,
        pressure: object,
        *,
        nodes: object = None,
        facets: object = None,
        schedule: object = None,
    ) -> None:
        """A pressure [Pa] (scalar, or (k,) per facet) pushing along the inward rest normal
        of the facets chosen as in `add_traction` (positive compresses the surface)."""
        chosen = self._facets(name, nodes, facets)
        pressures = finite_array(pressure, f"load {name!r} pressure", SolverError)
        if pressures.shape not in ((), (len(chosen),)):
            raise SolverError(
                f"load {name!r} pressure must be a scalar or have shape ({len(chosen)},) for "
                f"its {len(chosen)} facets, got {pressures.shape}"
            )
        normals = surface_loads.facet_normals(self.body.mesh, chosen)
        self._surface_load(name, chosen, -np.reshape(pressures, (-1, 1)) * normals, schedule)

    def _facets(self, name: str, nodes: object, facets: object) -> np.ndarray:
        """The outward boundary facets a surface load names (exactly one of nodes, facets)."""
        mesh, what = self.body.mesh, f"load {name!r}"
        if (nodes is None) == (facets is None):
            raise SolverError(f"{what}: give exactly one of nodes or facets")
        if facets is not None:
            return surface_loads.boundary_facets_of(mesh, facets, what)
        selected = np.atleast_1d(np.asarray(nodes))
        if selected.dtype.kind not in "iu":
            raise SolverError(f"{what}: nodes must be integer indices, got {selected.dtype}")
        bad = selected[(selected < 0) | (selected >= mesh.n_nodes)]
        if bad.size:
            raise SolverError(f"{what}: nodes {bad[:10].tolist()} are not nodes of the mesh")
        chosen = surface_loads.facets_on_nodes(mesh, selected)
        if chosen.size == 0:
            raise SolverError(f"{what}: no boundary facet has all its nodes among the given nodes")
        return chosen

    def _surface_load(
        self, name: str, facets: np.ndarray, tractions: np.ndarray, schedule: object
    ) -> None:
        body = self.body
        thickness = body.thickness if body.dim == 2 else 1.0
        nodes, forces = surface_loads.consistent_forces(body.mesh, facets, tractions, thickness)
        factor = surface_loads.as_schedule(schedule)
        force = forces if factor is None else surface_loads.ScheduledForce(forces, factor)
        self.problem.add_load(name, nodes, force)

    # Initial state and statics ---------------------------------------------------------------

    def set_initial(self, u: object = None, v: object = None) -> State:
        """Start from displacement u [m] and velocity v [m/s] (`State.start` shapes; None:
        zeros) with relaxed Maxwell memory, before the first step. The supports active now
        must hold: u and v on their DOFs must equal their targets."""
        if self.state.step != 0:
            raise SolverError(
                f"body {self.body.name!r}: the initial state is set before the first step, "
                f"not after {self.state.step} steps"
            )
        state = State.start(self.body, u, v, self.state.t)
        if not self.problem.inertia and np.any(state.v):
            raise SolverError(
                f"body {self.body.name!r} is quasi-static (inertia off): it has no initial velocity"
            )
        self._check_supports(state, given={"u": u is not None, "v": v is not None})
        self.check(state)
        self.state = state
        if self.account is not None:
            self.account = EnergyAccount.start(self.problem, state)
        self._start_ledger()
        return state

    def _check_supports(self, state: State, given: dict[str, bool]) -> None:
        """Refuse a given initial u or v off the targets of the constraints active at its
        time (to 1e-9 relative)."""
        t, dim = state.t, self.body.dim
        active = self.problem.constraints.active(t, tol=1e-9 * self.dt)
        targets = {"u": active.targets(t, dim), "v": active.target_velocities(t, dim)}
        for quantity, wanted in targets.items():
            if not given[quantity]:
                continue
            values = getattr(state, quantity)[active.dofs]
            scale = max(largest_magnitude(values), largest_magnitude(wanted))
            off = largest_magnitude(values - wanted)
            if off > 1e-9 * scale:
                raise SolverError(
                    f"body {self.body.name!r}: initial {quantity} differs by {off:.3g} from "
                    f"the targets of the constraints active at t={t:g} s "
                    f"({list(active.names)}) on their DOFs"
                )

    def equilibrium(self, set_state: bool = False) -> StaticSolution:
        """The relaxed static equilibrium under the loads, gravity and supports at the
        current time (`softmj.core.statics.solve_static`); `set_state` starts from it (at
        rest, before the first step)."""
        solution = solve_static(self.problem, self.state.t)
        if set_state:
            self.set_initial(u=solution.u)
        return solution

    # Stepping --------------------------------------------------------------------------------

    def step(self, contact: ContactCallback | None = None) -> State:
        """Advance one step; `contact` (implicit integrators only) adds contact forces
        solved inside the step (see `softmj.core.integrators.context.StepContext`)."""
        if contact is None:
            new, energy = self.integrator.step(
                self.problem, self.state, self.dt, with_energy=self.account is not None
            )
        elif isinstance(self.integrator, Implicit):
            new, energy = self.integrator.step(
                self.problem, self.state, self.dt, self.account is not None, contact
            )
        else:
            raise SolverError(f"contact needs an implicit integrator, not {self.integrator.name!r}")
        before = self.state
        self._accept(new)
        if self.ledger is not None and energy is not None:
            self.ledger.add(before, energy)
        if self.account is not None and energy is not None:
            self.account.add(self.problem, new, energy)
        return new

    def check(self, state: State) -> None:
        """Raise DivergenceError if `state` is not finite or its displacement runs away."""
        for quantity in ("u", "v", "zeta"):
            size = largest_magnitude(getattr(state, quantity))
            if not math.isfinite(size):
                raise self.divergence(state.step, state.t, quantity, "is not finite")
            if quantity == "u" and size > self._runaway:
                raise self.divergence(state.step, state.t, "u", f"exceeds {self._runaway:.3g} m")

    def runaway_check(
        self, step: int, t: float, quantity: str, values: np.ndarray, scale: float
    ) -> None:
        """Raise DivergenceError naming step `step` at time t [s] if `values` (e.g. a velocity
        times dt [m]) is not finite or exceeds the runaway size; for checks inside a step."""
        size = largest_magnitude(values)
        if not math.isfinite(size):
            raise self.divergence(step, t, quantity, "is not finite")
        if scale * size > self._runaway:
            raise self.divergence(step, t, quantity, f"moves more than {self._runaway:.3g} m")

    def divergence(self, step: int, t: float, quantity: str, what: str) -> DivergenceError:
        """The error naming this body, the step (ending at time t [s]) and the quantity."""
        return DivergenceError(
            f"body {self.body.name!r} diverged at step {step} (t={t:.6g} s): "
            f"{quantity} {what}; try a smaller dt or the implicit integrator"
        )

    def _accept(self, state: State) -> None:
        self.check(state)
        self.state = state

    def run(
        self,
        until: float,
        record_every: int = 1,
        record: Sequence[str] = ("u",),
        observe: Callable[[State], None] | None = None,
    ) -> Records:
        """Step until time `until` [s]; record fields every `record_every` steps.

        `record` names state fields (u, v, zeta, multipliers) and derived element outputs
        (strain, stress, branch_stress, von_mises; see `softmj.core.outputs`).
        """
        if not math.isfinite(until):
            raise SolverError(f"run until must be a finite time [s], got {until!r}")
        if int(record_every) != record_every or record_every < 1:
            raise SolverError(f"record_every must be an integer >= 1, got {record_every!r}")
        unknown = set(record) - set(RECORDABLE)
        if unknown:
            raise SolverError(f"cannot record {sorted(unknown)}; recordable: {list(RECORDABLE)}")
        n_steps = int(round((until - self.state.t) / self.dt))
        records = Records(fields={name: [] for name in record})
        self._record(records, record)
        if isinstance(self.integrator, SEGMENT_INTEGRATORS):
            states = self._segment_states(n_steps)
        else:
            states = None
        for index in range(n_steps):
            if states is None:
                state = self.step()
            else:
                state = states[index]
                self._accept(state)
            if observe is not None:
                observe(state)
            if (index + 1) % record_every == 0 or index + 1 == n_steps:
                self._record(records, record)
        return records

    def _segment_states(self, n_steps: int) -> list[State]:
        """All states of a reference run, one call per stretch of one constraint set."""
        assert isinstance(self.integrator, SEGMENT_INTEGRATORS)
        t0, dt = self.state.t, self.dt
        times = t0 + dt * np.arange(1, n_steps + 1)
        keys = [self.problem.constraints.active(t - dt, tol=1e-9 * dt).key for t in times]
        states: list[State] = []
        current, start = self.state, 0
        for stop in range(1, n_steps + 1):
            if stop == n_steps or keys[stop] != keys[start]:
                chunk = self.integrator.integrate(self.problem, current, times[start:stop])
                states.extend(chunk)
                current, start = chunk[-1], stop
        return states

    def _record(self, records: Records, names: Sequence[str]) -> None:
        state = self.state
        records.t.append(state.t)
        for name in names:
            value = DERIVED[name](self.body, state) if name in DERIVED else getattr(state, name)
            records.fields[name].append(
                {k: v.copy() for k, v in value.items()} if isinstance(value, dict) else value.copy()
            )
        if self.account is not None:
            records.energy.append(self.account.totals())
