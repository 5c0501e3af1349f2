"""Geometric constraints A^T u = b(t) on node displacement components.

A constraint pins chosen components of chosen nodes to a displacement path b(t) relative to the
rest shape: fixed (b = 0), a piecewise-linear table, or any callable of time. Each constraint
has a name, so its multipliers (the constraint forces [N] it exerts on the body) can be read
per constraint. A constraint may be active only in a time window [start, end) — the lecture's
push is one constraint that ends at the release — and constraints can be added or removed
between steps. A row of A selects one DOF; two active constraints on one DOF conflict.

Error dynamics follow the lecture's Baumgarte form e'' + 2 alpha e' + alpha^2 e = 0 with
e = A^T u - b. Integrators that work at the acceleration level use it as written; the implicit
integrator imposes the same law discretized by backward differences on positions, which for
e = 0 at the start of a step pins the DOFs exactly on their path.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from softmj.core.validate import finite_array, largest_magnitude
from softmj.errors import ConstraintError

#: Relative step for differentiating callable paths by central differences.
PATH_FD_STEP = 1e-6


@dataclass(frozen=True)
class PiecewiseLinear:
    """A displacement table: linear between `times` [s], held constant outside them.

    values has shape (len(times),) (one value for all constrained components) or
    (len(times), ...) broadcastable to (n_nodes, n_components).
    """

    times: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        times = finite_array(self.times, "path times", ConstraintError)
        values = finite_array(self.values, "path values", ConstraintError)
        if times.ndim != 1 or len(times) < 1 or values.shape[:1] != times.shape:
            raise ConstraintError(
                f"path times must be 1D and match values' first axis, got {times.shape} and "
                f"{values.shape}"
            )
        if np.any(np.diff(times) <= 0):
            raise ConstraintError(f"path times must increase strictly, got {times.tolist()}")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "values", values)

    def _segment(self, t: float) -> int:
        """Index i of the segment times[i] <= t < times[i + 1] (t inside the table)."""
        return min(bisect_right(self.times.tolist(), t) - 1, len(self.times) - 2)

    def position(self, t: float) -> np.ndarray:
        if len(self.times) == 1 or t <= self.times[0]:
            return self.values[0]
        if t >= self.times[-1]:
            return self.values[-1]
        i = self._segment(t)
        s = (t - self.times[i]) / (self.times[i + 1] - self.times[i])
        return (1.0 - s) * self.values[i] + s * self.values[i + 1]

    def velocity(self, t: float) -> np.ndarray:
        if len(self.times) == 1 or t < self.times[0] or t >= self.times[-1]:
            return np.zeros_like(self.values[0])
        i = self._segment(t)
        return (self.values[i + 1] - self.values[i]) / (self.times[i + 1] - self.times[i])

    def acceleration(self, t: float) -> np.ndarray:
        return np.zeros_like(self.values[0])


@dataclass(frozen=True)
class FunctionPath:
    """A displacement path given by a callable of time; derivatives by central differences."""

    function: Callable[[float], object]
    time_scale: float = 1.0

    def position(self, t: float) -> np.ndarray:
        value = np.asarray(self.function(t), dtype=float)
        if not math.isfinite(largest_magnitude(value)):
            raise ConstraintError(f"path function returned a non-finite value at t={t}: {value}")
        return value

    def velocity(self, t: float) -> np.ndarray:
        h = PATH_FD_STEP * self.time_scale
        return (self.position(t + h) - self.position(t - h)) / (2 * h)

    def acceleration(self, t: float) -> np.ndarray:
        h = 1e3 * PATH_FD_STEP * self.time_scale
        return (self.position(t + h) - 2 * self.position(t) + self.position(t - h)) / h**2


Path = PiecewiseLinear | FunctionPath


def as_path(path: object) -> Path | None:
    """Accept None (fixed), a Path, a callable of time, or a (times, values) pair."""
    if path is None or isinstance(path, PiecewiseLinear | FunctionPath):
        return path
    if callable(path):
        return FunctionPath(path)
    if isinstance(path, tuple) and len(path) == 2:
        return PiecewiseLinear(np.asarray(path[0]), np.asarray(path[1]))
    raise ConstraintError(
        f"a constraint path must be None, a callable of time or (times, values), got {path!r}"
    )


@dataclass(frozen=True, kw_only=True)
class Constraint:
    """Pin displacement components of nodes to a path.

    Attributes:
        nodes: node indices, shape (k,).
        components: which displacement components (0=x, 1=y, 2=z); None means all.
        path: None (fixed at rest), a `PiecewiseLinear`, a `FunctionPath`, a callable t -> array
            or a (times, values) pair; values broadcast to (k, n_components) [m].
        start, end: the constraint is active for start <= t < end [s].
    """

    nodes: np.ndarray
    components: tuple[int, ...] | None = None
    path: object = None
    start: float = -np.inf
    end: float = np.inf

    def __post_init__(self) -> None:
        nodes = np.atleast_1d(np.array(self.nodes))
        if nodes.size == 0:
            raise ConstraintError("a constraint needs at least one node")
        if nodes.dtype.kind not in "iu":
            raise ConstraintError(f"constraint nodes must be integers, got {nodes.dtype}")
        nodes = nodes.astype(np.int64).ravel()
        if len(np.unique(nodes)) != len(nodes):
            raise ConstraintError(f"constraint lists a node twice: {nodes.tolist()}")
        nodes.setflags(write=False)
        object.__setattr__(self, "nodes", nodes)
        object.__setattr__(self, "path", as_path(self.path))
        if self.components is not None:
            object.__setattr__(self, "components", tuple(int(c) for c in self.components))
        if np.isnan(self.start) or np.isnan(self.end) or not self.start < self.end:
            raise ConstraintError(
                f"constraint window needs start < end, got {self.start}, {self.end}"
            )

    def active(self, t: float, tol: float = 0.0) -> bool:
        """True if start <= t < end, comparing with a tolerance `tol` [s] for float drift."""
        return bool(self.start - tol <= t < self.end - tol)

    def component_list(self, dim: int) -> tuple[int, ...]:
        return tuple(range(dim)) if self.components is None else self.components

    def dofs(self, dim: int) -> np.ndarray:
        """Constrained DOF indices, node-major, shape (k * n_components,)."""
        comps = np.array(self.component_list(dim))
        return (self.nodes[:, None] * dim + comps[None, :]).ravel()

    def _evaluate(self, values: np.ndarray, dim: int) -> np.ndarray:
        shape = (self.nodes.size, dim if self.components is None else len(self.components))
        if values.shape == shape:  # as broadcast_to gives it: a read-only view
            flat = values.ravel()
            flat.setflags(write=False)
            return flat
        try:
            return np.broadcast_to(values, shape).ravel()
        except ValueError:
            raise ConstraintError(
                f"constraint path value of shape {values.shape} does not broadcast to {shape}"
            ) from None

    def target(self, t: float, dim: int) -> np.ndarray:
        """Prescribed displacement of the constrained DOFs at time t [m]."""
        if self.path is None:
            return np.zeros(len(self.nodes) * len(self.component_list(dim)))
        return self._evaluate(self.path.position(t), dim)

    def target_velocity(self, t: float, dim: int) -> np.ndarray:
        if self.path is None:
            return np.zeros(len(self.nodes) * len(self.component_list(dim)))
        return self._evaluate(self.path.velocity(t), dim)

    def target_acceleration(self, t: float, dim: int) -> np.ndarray:
        if self.path is None:
            return np.zeros(len(self.nodes) * len(self.component_list(dim)))
        return self._evaluate(self.path.acceleration(t), dim)


@dataclass(frozen=True)
class ActiveSet:
    """The constraints active over a step, flattened to DOFs. `key` changes iff the set does."""

    names: tuple[str, ...]
    constraints: tuple[Constraint, ...]
    dofs: np.ndarray
    slices: tuple[slice, ...]
    key: tuple[str, ...]

    def targets(self, t: float, dim: int) -> np.ndarray:
        out = np.zeros(self.dofs.size)
        for constraint, s in zip(self.constraints, self.slices, strict=True):
            if constraint.path is not None:
                out[s] = constraint.target(t, dim)
        return out

    def target_velocities(self, t: float, dim: int) -> np.ndarray:
        if not self.constraints:
            return np.zeros(0)
        return np.concatenate([c.target_velocity(t, dim) for c in self.constraints])

    def target_accelerations(self, t: float, dim: int) -> np.ndarray:
        if not self.constraints:
            return np.zeros(0)
        return np.concatenate([c.target_acceleration(t, dim) for c in self.constraints])

    def split(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """Per-constraint views of a per-DOF array (e.g. multipliers)."""
        return {name: values[s] for name, s in zip(self.names, self.slices, strict=True)}


@dataclass
class ConstraintSet:
    """The named constraints of one body; validates nodes and components against it."""

    n_nodes: int
    dim: int
    constraints: dict[str, Constraint] = field(default_factory=dict)
    _serial: dict[str, int] = field(default_factory=dict, repr=False)
    _next_serial: int = field(default=0, repr=False)
    _cache: dict[tuple[bool, ...], ActiveSet] = field(default_factory=dict, repr=False)

    def add(self, name: str, constraint: Constraint) -> None:
        if not isinstance(constraint, Constraint):
            raise ConstraintError(f"constraint {name!r} must be a Constraint, got {constraint!r}")
        if name in self.constraints:
            raise ConstraintError(f"a constraint named {name!r} exists already")
        bad = constraint.nodes[(constraint.nodes < 0) | (constraint.nodes >= self.n_nodes)]
        if bad.size:
            raise ConstraintError(
                f"constraint {name!r} names unknown nodes {bad[:10].tolist()}; the body has "
                f"nodes 0..{self.n_nodes - 1}"
            )
        comps = constraint.component_list(self.dim)
        valid = all(c in range(self.dim) for c in comps) and len(set(comps)) == len(comps)
        if not comps or not valid:
            raise ConstraintError(
                f"constraint {name!r} components must be distinct values in "
                f"0..{self.dim - 1}, got {constraint.components}"
            )
        self.constraints[name] = constraint
        self._cache.clear()
        self._serial[name] = self._next_serial
        self._next_serial += 1
        try:
            self._check_conflicts(self.constraints.items())
        except ConstraintError:
            del self.constraints[name]
            raise

    def remove(self, name: str) -> Constraint:
        if name not in self.constraints:
            raise ConstraintError(
                f"no constraint named {name!r}; there are {sorted(self.constraints)}"
            )
        self._cache.clear()
        return self.constraints.pop(name)

    def _check_conflicts(self, items: Iterable[tuple[str, Constraint]]) -> None:
        owner: dict[int, tuple[str, Constraint]] = {}
        for name, constraint in items:
            for dof in constraint.dofs(self.dim).tolist():
                if dof in owner:
                    other_name, other = owner[dof]
                    overlap = max(constraint.start, other.start) < min(constraint.end, other.end)
                    if overlap:
                        raise ConstraintError(
                            f"constraints {other_name!r} and {name!r} both constrain node "
                            f"{dof // self.dim} component {dof % self.dim} in overlapping time "
                            f"windows"
                        )
                owner[dof] = (name, constraint)

    def active(self, t: float, tol: float = 0.0) -> ActiveSet:
        """The set active at time t (start <= t < end, within `tol` [s])."""
        flags = tuple(c.active(t, tol) for c in self.constraints.values())
        if flags in self._cache:
            return self._cache[flags]
        items = [(n, c) for (n, c), on in zip(self.constraints.items(), flags, strict=True) if on]
        names = tuple(n for n, _ in items)
        constraints = tuple(c for _, c in items)
        dof_blocks = [c.dofs(self.dim) for c in constraints]
        sizes = np.cumsum([0] + [len(b) for b in dof_blocks])
        slices = tuple(slice(int(a), int(b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        dofs = np.concatenate(dof_blocks) if dof_blocks else np.zeros(0, np.int64)
        key = tuple(f"{n}#{self._serial[n]}" for n in names)
        self._cache[flags] = ActiveSet(names, constraints, dofs, slices, key)
        return self._cache[flags]
