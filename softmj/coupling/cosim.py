"""Co-simulation of softmj soft bodies with a MuJoCo model (DESIGN.md section 3).

One coupling step of length dt, from t_n:

1. read the pose and velocity of every geom that may touch a soft body, and of every finger
   body holding a grasp;
2. per soft body: contact candidates between its boundary nodes and those geoms (in the geom
   frame, exact signed distances), then one implicit FE step whose contact callback solves
   non-penetration and Coulomb friction against the geoms' surface velocities; grasps are
   moving constraints of the step (rows of A);
3. the exact opposite of every contact force and grasp multiplier goes to the MuJoCo body it
   came from, as a wrench about the body's centre of mass (xfrc_applied, rewritten each step):
   xfrc[b] = sum_i [-f_i, (p_i - xipos_b) x -f_i], f_i the world force on the soft node at p_i;
4. `substeps` MuJoCo steps of dt / substeps (the model's timestep is set to that);
5. a light record of what was exchanged.

Action equals reaction to round-off: the wrench is built from the very forces the soft step
used, mapped to the world by the body's placement.
"""

from __future__ import annotations

import math
import time as clock
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from softmj.core.body import Body
from softmj.core.contact import ContactSet, ContactSolver
from softmj.core.integrators.implicit import Implicit, StepContext
from softmj.core.problem import DEFAULT_ALPHA, State
from softmj.core.simulation import Simulation
from softmj.coupling.detect import Candidates, GeomState, find_candidates
from softmj.coupling.grasp import FingerMotion, Grasp, anchor
from softmj.coupling.mujoco_side import GeomInfo, MujocoSide, lookup, names
from softmj.coupling.placement import Placement
from softmj.coupling.record import BodyStep, Exchange, StepRecord, Timings
from softmj.errors import CouplingError, DivergenceError

#: Default contact detection margin [m] (grown with the relative speed, see detect.py).
DEFAULT_MARGIN = 2e-3
#: Default distance [m] within which a node counts as touching a pad at a grasp event.
DEFAULT_GRASP_MARGIN = 1e-3
#: A displacement larger than this many body sizes counts as divergence.
RUNAWAY_SIZES = 1e3


@dataclass(frozen=True, kw_only=True)
class SoftBodySpec:
    """A soft body to co-simulate.

    Attributes:
        name: unique name (messages, records).
        body: the softmj Body (2D bodies: the world x-z plane, see Placement).
        placement: pose of the body's rest frame in the world; identity if None.
        contype, conaffinity: MuJoCo contact bits of the soft body (geoms it may touch follow
            MuJoCo's filter); ignored when `geoms` is given.
        geoms: explicit geom names to touch (overrides the bits).
        friction: the body's friction coefficient (pair: max with the geom's, as MuJoCo);
            None uses the geom's.
        margin: contact detection margin [m].
        gravity: apply the MuJoCo model's gravity to the body.
        inertia: False for a quasi-static body.
        alpha: Baumgarte constant [1/s] of the constraints.
        energy: keep the core's exact energy account (contacts' work included) in
            `soft.sim.account`.
    """

    name: str
    body: Body
    placement: Placement | None = None
    contype: int = 1
    conaffinity: int = 1
    geoms: Sequence[str] | None = None
    friction: float | None = None
    margin: float = DEFAULT_MARGIN
    gravity: bool = True
    inertia: bool = True
    alpha: float = DEFAULT_ALPHA
    energy: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.body, Body):
            raise CouplingError(f"soft body {self.name!r}: body must be a Body, got {self.body!r}")
        placement = self.placement or Placement(dim=self.body.dim)
        if placement.dim != self.body.dim:
            raise CouplingError(
                f"soft body {self.name!r} is {self.body.dim}D but its placement is {placement.dim}D"
            )
        object.__setattr__(self, "placement", placement)
        if not (math.isfinite(self.margin) and self.margin > 0):
            raise CouplingError(f"soft body {self.name!r} margin must be > 0 m, got {self.margin}")
        if self.friction is not None and not (math.isfinite(self.friction) and self.friction >= 0):
            raise CouplingError(
                f"soft body {self.name!r} friction must be >= 0, got {self.friction}"
            )


class SoftBody:
    """A soft body inside a co-simulation: its spec, core Simulation, geoms and grasps.

    Constraints and loads go through the core Simulation (`fix`, `prescribe`, `add_load`,
    `release` are forwarded to it).
    """

    def __init__(
        self,
        spec: SoftBodySpec,
        side: MujocoSide,
        dt: float,
        integrator: Implicit,
        solver: ContactSolver,
    ) -> None:
        self.spec, self.name = spec, spec.name
        self.placement: Placement = spec.placement  # type: ignore[assignment]
        gravity = self.placement.gravity(side.model.opt.gravity) if spec.gravity else None
        self.sim = Simulation(
            spec.body,
            dt=dt,
            integrator=integrator,
            gravity=gravity,
            inertia=spec.inertia,
            alpha=spec.alpha,
            energy=spec.energy,
        )
        self.geoms: list[GeomInfo] = side.touching_geoms(spec.contype, spec.conaffinity, spec.geoms)
        self.boundary = spec.body.mesh.boundary_nodes()
        self.solver = solver
        self.grasps: dict[int, Grasp] = {}  # by pad geom id
        self.last_candidates = Candidates.empty(spec.body.dim)
        self.last_forces = np.zeros((0, spec.body.dim))
        self._runaway = RUNAWAY_SIZES * float(np.ptp(spec.body.mesh.points, axis=0).max())

    def fix(self, *args, **kwargs) -> None:
        self.sim.fix(*args, **kwargs)

    def prescribe(self, *args, **kwargs) -> None:
        self.sim.prescribe(*args, **kwargs)

    def add_load(self, *args, **kwargs) -> None:
        self.sim.add_load(*args, **kwargs)

    def release(self, name: str) -> None:
        self.sim.release(name)

    @property
    def state(self) -> State:
        return self.sim.state

    @property
    def dim(self) -> int:
        return self.spec.body.dim

    def positions(self) -> np.ndarray:
        """Current node positions in the core frame [m], shape (n_nodes, dim)."""
        return self.state.positions(self.spec.body)

    def world_positions(self) -> np.ndarray:
        """Current node positions in the world [m], shape (n_nodes, 3)."""
        return self.placement.to_world(self.positions())

    def held_nodes(self) -> np.ndarray:
        if not self.grasps:
            return np.zeros(0, np.int64)
        return np.concatenate([g.nodes for g in self.grasps.values()])

    def check(self, state: State) -> None:
        """DivergenceError naming the body and the step if the state is not finite or runs away."""
        for quantity in ("u", "v", "zeta"):
            if not math.isfinite(float(getattr(state, quantity).sum())):
                self._diverged(state, quantity, "is not finite")
        if state.u.size and np.abs(state.u).max() > self._runaway:
            self._diverged(state, "u", f"exceeds {self._runaway:.3g} m")

    def check_free(self, context: StepContext) -> None:
        """DivergenceError if the step's free velocity is already not finite or runs away
        (checked before the contact solve, which would overflow on it)."""
        w = context.w_free
        fake = context.state.evolve(t=context.t0 + context.dt, step=context.state.step + 1)
        if not math.isfinite(float(w.sum())):
            self._diverged(fake, "free velocity w", "is not finite")
        if w.size and context.dt * np.abs(w).max() > self._runaway:
            self._diverged(fake, "free velocity w", f"moves more than {self._runaway:.3g} m")

    def _diverged(self, state: State, quantity: str, what: str) -> None:
        raise DivergenceError(
            f"soft body {self.name!r} diverged at step {state.step} (t={state.t:.6g} s): "
            f"{quantity} {what}; nothing was sent to MuJoCo"
        )


@dataclass
class _Pending:
    """Forces of one soft body on MuJoCo bodies in the current step (world frame)."""

    wrenches: np.ndarray  # (nbody, 6) on the MuJoCo bodies
    exchanges: list[Exchange] = field(default_factory=list)


class CoSimulation:
    """Soft bodies stepped with a MuJoCo model; see the module docstring.

    Args:
        model: an MjModel or a path to an MJCF file.
        bodies: the soft bodies.
        dt: coupling (soft) step [s].
        substeps: MuJoCo steps per coupling step; the model's timestep is set to dt / substeps.
        integrator: "implicit" (backward Euler), "trapezoid" or an `Implicit` instance.
        keyframe: keyframe to start from; "home" is used if the model has one, None resets.
        contact_options: keyword arguments of each body's softmj.core.contact.ContactSolver
            (rtol, max_iterations, max_push_out_speed).
        grasp_margin: distance [m] within which a node counts as touching a pad at a grasp.
        record: keep a StepRecord per step in `self.records`; record_state: with u.
    """

    def __init__(
        self,
        model: mujoco.MjModel | str | Path,
        bodies: Sequence[SoftBodySpec],
        *,
        dt: float = 1e-3,
        substeps: int = 1,
        integrator: str | Implicit = "implicit",
        keyframe: str | None = "home",
        contact_options: dict | None = None,
        grasp_margin: float = DEFAULT_GRASP_MARGIN,
        record: bool = True,
        record_state: bool = True,
    ) -> None:
        if isinstance(model, str | Path):
            path = Path(model)
            if not path.is_file():
                raise CouplingError(f"MuJoCo model file {str(path)!r} does not exist")
            model = mujoco.MjModel.from_xml_path(str(path))
        if not isinstance(model, mujoco.MjModel):
            raise CouplingError(f"model must be an MjModel or a path, got {model!r}")
        if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
            raise CouplingError(f"dt must be > 0 s, got {dt!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise CouplingError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.dt, self.substeps = float(dt), substeps
        model.opt.timestep = self.dt / substeps
        data = mujoco.MjData(model)
        self._reset(model, data, keyframe)
        self.mujoco = MujocoSide(model, data)
        self.integrator = self._integrator(integrator)
        options = dict(contact_options or {})
        self.grasp_margin = float(grasp_margin)
        seen: set[str] = set()
        self.bodies: dict[str, SoftBody] = {}
        for spec in bodies:
            if not isinstance(spec, SoftBodySpec):
                raise CouplingError(f"bodies must be SoftBodySpec, got {spec!r}")
            if spec.name in seen:
                raise CouplingError(f"two soft bodies are named {spec.name!r}")
            seen.add(spec.name)
            # one integrator per body: each caches its own factorization
            own = Implicit(self.integrator.theta)
            solver = ContactSolver(**options)
            self.bodies[spec.name] = SoftBody(spec, self.mujoco, self.dt, own, solver)
        self.time, self.step_index = 0.0, 0
        self.record, self.record_state = record, record_state
        self.records: list[StepRecord] = []
        self.timings = Timings()
        self._last: StepRecord | None = None

    # Setup -----------------------------------------------------------------------------------

    @staticmethod
    def _reset(model: mujoco.MjModel, data: mujoco.MjData, keyframe: str | None) -> None:
        if keyframe is None:
            mujoco.mj_resetData(model, data)
        else:
            key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, keyframe)
            if key < 0 and keyframe != "home":
                keys = [model.key(i).name for i in range(model.nkey)]
                raise CouplingError(f"unknown keyframe {keyframe!r}; valid keyframes: {keys}")
            if key < 0:
                mujoco.mj_resetData(model, data)
            else:
                mujoco.mj_resetDataKeyframe(model, data, key)
        mujoco.mj_forward(model, data)

    @staticmethod
    def _integrator(spec: str | Implicit) -> Implicit:
        if isinstance(spec, Implicit):
            return spec
        if spec == "implicit":
            return Implicit(1.0)
        if spec == "trapezoid":
            return Implicit(0.5)
        raise CouplingError(
            f"co-simulation needs an implicit integrator with a contact hook; got {spec!r}, "
            "valid: 'implicit', 'trapezoid' or an Implicit instance"
        )

    @property
    def last(self) -> StepRecord | None:
        """The record of the last coupling step (kept even when `record` is False)."""
        return self._last

    def names(self, kind: str) -> list[str]:
        """Names of MuJoCo objects of a kind ("body", "geom", "actuator", "joint")."""
        return names(self.mujoco.model, kind)

    def soft(self, name: str) -> SoftBody:
        """The soft body of that name; CouplingError listing the valid names otherwise."""
        if name not in self.bodies:
            raise CouplingError(
                f"unknown soft body {name!r}; valid soft bodies: {list(self.bodies)}"
            )
        return self.bodies[name]

    def _selected(self, bodies: Sequence[str] | None) -> list[SoftBody]:
        return list(self.bodies.values()) if bodies is None else [self.soft(b) for b in bodies]

    # Controls --------------------------------------------------------------------------------

    def set_ctrl(self, actuator: str, value: float) -> None:
        """Set an actuator's control (checked finite)."""
        self.mujoco.set_ctrl(lookup(self.mujoco.model, "actuator", actuator), value)

    def set_mocap(self, body: str, position: object, **kwargs: object) -> None:
        """Move a mocap body (checked finite); see MujocoSide.set_mocap for the options."""
        self.mujoco.set_mocap(lookup(self.mujoco.model, "body", body), position, **kwargs)

    # Grasps ----------------------------------------------------------------------------------

    def _motion(self, body: int) -> FingerMotion:
        position, rotation = self.mujoco.body_pose(body)
        angular, linear = self.mujoco.body_velocity(body)
        return FingerMotion(self.time, position, rotation, linear, angular)

    def grasp(self, geoms: Sequence[str], bodies: Sequence[str] | None = None) -> dict[str, int]:
        """Attach the nodes touching each pad geom to the pad's body; returns nodes per geom."""
        if isinstance(geoms, str):
            geoms = [geoms]
        side = self.mujoco
        attached: dict[str, int] = {}
        for geom_name in geoms:
            g = side.id("geom", geom_name)
            finger = int(side.model.geom_bodyid[g])
            for soft in self._selected(bodies):
                if g in soft.grasps:
                    continue
                nodes = self._touching(soft, g)
                attached[geom_name] = attached.get(geom_name, 0) + int(nodes.size)
                if nodes.size == 0:
                    continue
                motion = self._motion(finger)
                anchors = anchor(soft.placement, soft.positions()[nodes], motion)
                grasp = Grasp(f"grasp:{geom_name}", g, finger, nodes, anchors, motion)
                rest = soft.spec.body.mesh.points
                soft.sim.add_constraint(
                    grasp.name, grasp.constraint(soft.placement, rest, start=self.time)
                )
                soft.grasps[g] = grasp
        return attached

    def _touching(self, soft: SoftBody, g: int) -> np.ndarray:
        """Free boundary nodes pressed by geom g last step or within the grasp margin of it."""
        pushed = np.zeros(0, np.int64)
        slots = [i for i, info in enumerate(soft.geoms) if info.id == g]
        if soft.last_candidates.size and slots:
            c = soft.last_candidates
            on = np.isin(c.obstacle, slots) & (np.abs(soft.last_forces).sum(axis=1) > 0)
            pushed = c.nodes[on]
        info = next((i for i in soft.geoms if i.id == g), None) or self.mujoco.geom(g)
        state = self.geom_state(info)
        found = find_candidates(
            soft.placement,
            soft.positions(),
            np.zeros_like(soft.positions()),
            soft.boundary,
            [info],
            [state],
            self.grasp_margin,
            0.0,
        )
        near = found.nodes[found.gap <= self.grasp_margin]
        nodes = np.union1d(pushed, near)
        taken = set(soft.held_nodes().tolist())
        for constraint in soft.sim.problem.constraints.constraints.values():
            taken.update(constraint.nodes.tolist())
        return np.array([n for n in nodes.tolist() if n not in taken], dtype=np.int64)

    def release(self, geoms: Sequence[str], bodies: Sequence[str] | None = None) -> None:
        """Remove the grasps of these pad geoms (nodes are free from the next step)."""
        if isinstance(geoms, str):
            geoms = [geoms]
        for geom_name in geoms:
            g = self.mujoco.id("geom", geom_name)
            for soft in self._selected(bodies):
                grasp = soft.grasps.pop(g, None)
                if grasp is not None:
                    soft.sim.release(grasp.name)

    def contact_force(self, geom: str, bodies: Sequence[str] | None = None) -> float:
        """Magnitude of the last step's total force [N] between a geom and the soft bodies
        (contacts and grasp multipliers)."""
        g = self.mujoco.id("geom", geom)
        if self._last is None:
            return 0.0
        total = np.zeros(3)
        for soft in self._selected(bodies):
            step = self._last.bodies.get(soft.name)
            if step is None:
                continue
            total += step.contact_forces[step.contact_geoms == g].sum(axis=0)
            total += step.grasp_forces[step.grasp_geoms == g].sum(axis=0)
        return float(np.linalg.norm(total))

    # Stepping --------------------------------------------------------------------------------

    def geom_state(self, info: GeomInfo) -> GeomState:
        """Pose, velocity and bounding radius of a geom now (world frame)."""
        position, rotation = self.mujoco.geom_pose(info.id)
        angular, linear = self.mujoco.geom_velocity(info.id)
        rbound = float(self.mujoco.model.geom_rbound[info.id]) if info.kind != "plane" else 0.0
        return GeomState(position, rotation, linear, angular, rbound)

    def step(self) -> StepRecord:
        """One coupling step (see the module docstring)."""
        side, dt = self.mujoco, self.dt
        tick = clock.perf_counter()
        side.begin_step(dt)
        states: dict[int, GeomState] = {}
        for soft in self.bodies.values():
            for info in soft.geoms:
                if info.id not in states:
                    states[info.id] = self.geom_state(info)
            for grasp in soft.grasps.values():
                grasp.motion.update(self._motion(grasp.body))
        xipos = side.data.xipos.copy()
        nbody = side.model.nbody
        wrenches = np.zeros((nbody, 6))
        record = StepRecord(t=self.time, step=self.step_index)
        self.timings.exchange += clock.perf_counter() - tick
        for soft in self.bodies.values():
            body_step = self._soft_step(soft, [states[i.id] for i in soft.geoms], xipos)
            tick = clock.perf_counter()
            for exchange in body_step.exchanges:
                wrenches[exchange.body] += exchange.applied
            record.bodies[soft.name] = body_step
            self.timings.exchange += clock.perf_counter() - tick
        tick = clock.perf_counter()
        side.write_wrenches(wrenches, self.step_index)
        record.applied = wrenches
        record.xfrc = side.data.xfrc_applied.copy()
        record.xipos = xipos
        self.timings.exchange += clock.perf_counter() - tick
        tick = clock.perf_counter()
        side.step(self.substeps, self.step_index, h=dt / self.substeps)
        self.timings.mujoco += clock.perf_counter() - tick
        self.time += dt
        self.step_index += 1
        self.timings.steps += 1
        self._last = record
        if self.record:
            self.records.append(record)
        return record

    def _soft_step(self, soft: SoftBody, states: list[GeomState], xipos: np.ndarray) -> BodyStep:
        dim, dt = soft.dim, self.dt
        tick = clock.perf_counter()
        held = soft.held_nodes()
        free = np.setdiff1d(soft.boundary, held) if held.size else soft.boundary
        velocities = soft.state.v.reshape(-1, dim)
        candidates = find_candidates(
            soft.placement,
            soft.positions(),
            velocities,
            free,
            soft.geoms,
            states,
            soft.spec.margin,
            dt,
            soft.spec.friction,
        )
        self.timings.detect += clock.perf_counter() - tick
        tick = clock.perf_counter()
        solved: dict[str, np.ndarray] = {}
        contacts = ContactSet(
            nodes=candidates.nodes,
            normal=candidates.normal,
            gap=candidates.gap,
            obstacle_velocity=candidates.obstacle_velocity,
            friction=candidates.friction,
            obstacle=candidates.obstacle,
        )

        def contact(context: StepContext) -> np.ndarray:
            soft.check_free(context)
            result = soft.solver.solve(context, contacts, dim)
            solved["force"], solved["forces"] = result.force, result.forces
            return result.force

        sim = soft.sim
        if not candidates.size:
            soft.solver.reset()
        new, energy = sim.integrator.step(
            sim.problem,
            sim.state,
            dt,
            with_energy=sim.account is not None,
            contact=contact if candidates.size else None,
        )
        soft.check(new)
        forces = solved.get("forces", np.zeros((0, dim)))
        nodal = solved.get("force", np.zeros(soft.spec.body.n_dofs))
        if not (np.all(np.isfinite(forces)) and np.all(np.isfinite(nodal))):
            raise DivergenceError(
                f"soft body {soft.name!r}: non-finite contact force at step {new.step} "
                f"(t={new.t:.6g} s); nothing was sent to MuJoCo"
            )
        sim.state = new
        if sim.account is not None and energy is not None:
            sim.account.add(sim.problem, new, energy)
        self.timings.solve += clock.perf_counter() - tick
        tick = clock.perf_counter()
        soft.last_candidates, soft.last_forces = candidates, forces
        body_step = self._exchange(soft, candidates, forces, nodal, xipos)
        self.timings.exchange += clock.perf_counter() - tick
        return body_step

    def _exchange(
        self,
        soft: SoftBody,
        candidates: Candidates,
        forces: np.ndarray,
        nodal: np.ndarray,
        xipos: np.ndarray,
    ) -> BodyStep:
        """World forces on the soft body per MuJoCo body, and the opposite wrenches."""
        placement, state = soft.placement, soft.state
        world_nodes = soft.world_positions()
        geom_ids = np.array([info.id for info in soft.geoms], dtype=np.int64)
        geom_bodies = np.array([info.body for info in soft.geoms], dtype=np.int64)
        active = np.flatnonzero(np.any(forces != 0.0, axis=1)) if forces.size else np.zeros(0, int)
        contact_points = world_nodes[candidates.nodes[active]]
        contact_forces = placement.vectors_to_world(forces[active])
        contact_geoms = geom_ids[candidates.obstacle[active]]
        contact_bodies = geom_bodies[candidates.obstacle[active]]
        grasp_points, grasp_forces, grasp_geoms, grasp_bodies = [], [], [], []
        for grasp in soft.grasps.values():
            multipliers = state.multipliers.get(grasp.name)
            if multipliers is None:
                continue
            grasp_points.append(world_nodes[grasp.nodes])
            grasp_forces.append(placement.vectors_to_world(multipliers.reshape(-1, soft.dim)))
            grasp_geoms.append(np.full(grasp.nodes.size, grasp.geom))
            grasp_bodies.append(np.full(grasp.nodes.size, grasp.body))
        step = BodyStep(
            contact_points=contact_points,
            contact_forces=contact_forces,
            contact_geoms=contact_geoms,
            contact_nodes=candidates.nodes[active],
            contact_bodies=contact_bodies,
            grasp_points=_stack(grasp_points, (0, 3)),
            grasp_forces=_stack(grasp_forces, (0, 3)),
            grasp_geoms=_stack(grasp_geoms, (0,), np.int64),
            grasp_bodies=_stack(grasp_bodies, (0,), np.int64),
            u=state.u.copy() if self.record_state else None,
            contact_total=placement.vectors_to_world(nodal.reshape(-1, soft.dim)).sum(axis=0),
        )
        points = np.concatenate([contact_points, step.grasp_points])
        on_soft = np.concatenate([contact_forces, step.grasp_forces])
        owners = np.concatenate([contact_bodies, step.grasp_bodies])
        for b in np.unique(owners).tolist():
            mine = owners == b
            f = on_soft[mine]
            arms = points[mine] - xipos[b]
            force, torque = f.sum(axis=0), np.cross(arms, f).sum(axis=0)
            step.exchanges.append(
                Exchange(
                    body=int(b),
                    force_on_soft=force,
                    torque_on_soft=torque,
                    applied=np.concatenate([-force, -torque]),
                )
            )
        return step

    def run(self, until: float, observe: Callable[[CoSimulation], None] | None = None) -> None:
        """Step until time `until` [s] (controls as they are; see ScenarioRunner for scripts)."""
        n_steps = int(round((until - self.time) / self.dt))
        for _ in range(n_steps):
            self.step()
            if observe is not None:
                observe(self)


def _stack(parts: list[np.ndarray], empty: tuple[int, ...], dtype: type = float) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(empty, dtype)
