"""Corotational kinematics checked against closed forms and published tables.

Each test states where its expected value comes from: rigid motion (no strain, so no force
and no energy), Hooke's law, conservation of angular momentum, the spinning-disk solution of
Timoshenko & Goodier, the elastica tables of Bisshopp & Drucker / Mattiasson. Deformation
gradients and inversion counts are computed here from the displacements, not by the code
under test.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softmj.core import meshgen, outputs
from softmj.core.body import Body
from softmj.core.energy import EnergyAccount, stored_energies
from softmj.core.integrators.corotational import element_pass
from softmj.core.integrators.implicit import Implicit
from softmj.core.mesh import Mesh
from softmj.core.problem import State
from softmj.core.rheology import Elastic, KelvinVoigt, Material, Maxwell
from softmj.core.simulation import Simulation
from softmj.core.statics import solve_static
from softmj.errors import SceneError, SolverError
from softmj.scene import assemble, build, load_scene

E_MODULUS, NU, DENSITY = 1e5, 0.3, 1000.0


def lame_pair(E: float, nu: float) -> tuple[float, float]:
    """Lamé's lambda and mu of (E, nu) (3D / plane strain), the textbook formulas."""
    return E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))


def rotation(dim: int, angle: float, axis: tuple[float, ...] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """The rotation by `angle` [rad]: in the plane (2D), or about `axis` by Rodrigues (3D)."""
    c, s = np.cos(angle), np.sin(angle)
    if dim == 2:
        return np.array([[c, -s], [s, c]])
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * cross + (1 - c) * cross @ cross


def mapped(mesh: Mesh, A: np.ndarray, shift: np.ndarray | None = None) -> np.ndarray:
    """The displacement (n_dofs,) that moves every node X to A X + shift."""
    X = mesh.points
    x = X @ A.T + (0.0 if shift is None else shift)
    return (x - X).ravel()


def small_2d(kinematics: str, material: Material | None = None) -> Body:
    """A 0.2 x 0.1 m plane-strain slab of 4 x 2 squares (elastic unless `material`)."""
    mesh = meshgen.rectangle(0.2, 0.1, 5, 3, diagonal="alternating")
    return Body(
        mesh=mesh,
        material=material or Elastic(E_MODULUS, NU),
        density=DENSITY,
        thickness=0.01,
        kinematics=kinematics,
    )


def small_3d(kinematics: str, material: Material | None = None) -> Body:
    """A 0.2 x 0.1 x 0.1 m box of 3 x 2 x 2 cubes (elastic unless `material`)."""
    mesh = meshgen.box((0.2, 0.1, 0.1), (4, 3, 3))
    return Body(
        mesh=mesh,
        material=material or Elastic(E_MODULUS, NU),
        density=DENSITY,
        kinematics=kinematics,
    )


BODIES = {"2d": small_2d, "3d": small_3d}


def elastic_force(body: Body, u: np.ndarray) -> np.ndarray:
    """The springs' internal force (n_dofs,) at displacement u: K u for linear kinematics,
    the corotational element pass (no rate, no memory) otherwise."""
    if body.kinematics == "linear":
        return body.matrix(body.spring_data) @ u
    cells = body.mesh.n_cells
    no_pairs = np.zeros((cells, 2))
    no_stress = np.zeros((cells, body.n_strain))
    return element_pass(body, u, u, None, 1.0, no_pairs, no_stress)[2]


def stored(body: Body, u: np.ndarray) -> float:
    """The body's stored elastic energy [J] at displacement u (no memory)."""
    return sum(stored_energies(body, State.rest(body).evolve(u=u)).values())


def volume(body: Body) -> float:
    return float(body.volumes.sum())


def determinants(mesh: Mesh, u: np.ndarray) -> np.ndarray:
    """det F of each element (n_cells,) from its current and rest edge vectors."""
    x = mesh.points + u.reshape(mesh.points.shape)
    corners, rest = x[mesh.cells], mesh.points[mesh.cells]
    current_edges = corners[:, 1:] - corners[:, :1]
    rest_edges = rest[:, 1:] - rest[:, :1]
    return np.linalg.det(current_edges) / np.linalg.det(rest_edges)


# 1. Rigid rotations ----------------------------------------------------------------------


@pytest.mark.parametrize("dim", sorted(BODIES))
@pytest.mark.parametrize("degrees", [90, 180, 270, 360])
def test_a_rigid_rotation_costs_no_force_and_no_energy(dim, degrees):
    """x = Q X + c has no strain: corotational elements feel nothing (round-off), while the
    linear element's strain of the same motion is sym(Q - I), whose stored energy for a
    rotation by a in the x-y plane is 2 (lam + mu) (1 - cos a)^2 per unit volume (plane
    strain in 2D), the reason for corotational kinematics."""
    corotational = BODIES[dim]("corotational")
    linear = BODIES[dim]("linear")
    d = corotational.dim
    Q = rotation(d, np.radians(degrees), (0.0, 0.0, 1.0))
    u = mapped(corotational.mesh, Q, shift=np.full(d, 0.05))
    size = float(np.ptp(corotational.mesh.points, axis=0).max())
    force_scale = E_MODULUS * volume(corotational) / size  # a unit strain's nodal force
    energy_scale = E_MODULUS * volume(corotational)  # a unit strain's energy
    assert np.abs(elastic_force(corotational, u)).max() <= 1e-12 * force_scale
    assert abs(stored(corotational, u)) <= 1e-12 * energy_scale
    lam, mu = lame_pair(E_MODULUS, NU)
    inflated = 2 * (lam + mu) * (1 - np.cos(np.radians(degrees))) ** 2 * volume(linear)
    assert stored(linear, u) == pytest.approx(inflated, rel=1e-9, abs=1e-12 * energy_scale)
    if degrees != 360:  # a full turn is the identity map: nothing for linear elements either
        assert np.abs(elastic_force(linear, u)).max() > 0.1 * force_scale


# 2. A spinning free body -----------------------------------------------------------------


def spinning(integrator: str | Implicit, energy: bool) -> Simulation:
    """A free 4x4x4-node elastic cube set spinning about a tilted axis through its centre
    (v = omega x X), with the energy account (if `energy`) started from that state."""
    mesh = meshgen.box((0.1, 0.1, 0.1), (4, 4, 4), origin=(-0.05, -0.05, -0.05))
    body = Body(
        mesh=mesh, material=Elastic(E_MODULUS, NU), density=DENSITY, kinematics="corotational"
    )
    sim = Simulation(body, dt=1e-3, integrator=integrator, energy=energy)
    v = np.cross([3.0, 5.0, 20.0], mesh.points).ravel()  # [rad/s] x [m]
    sim.state = sim.state.evolve(v=v, w=v.copy())
    if energy:
        sim.account = EnergyAccount.start(sim.problem, sim.state)
    return sim


def angular_momentum(body: Body, state: State) -> np.ndarray:
    """sum_a x_a x p_a with the nodal momenta p = M v [kg m^2/s]."""
    x = state.positions(body)
    p = (body.mass_matrix() @ state.v).reshape(x.shape)
    return np.cross(x, p).sum(axis=0)


@pytest.mark.slow
def test_a_spinning_body_keeps_its_angular_momentum_under_the_trapezoid():
    """Internal forces of a polar-decomposition corotational element carry no net torque
    (its stretch and isotropic stress commute), and the trapezoid with the rotations settled
    at the midpoint (`Implicit(rotations="settled")`) conserves angular momentum: it must stay
    to 1e-8 over 1000 steps (3 turns). (The energy account is checked under backward Euler
    below.)"""
    sim = spinning(Implicit(theta=0.5, rotations="settled"), energy=False)
    start = angular_momentum(sim.body, sim.state)
    sim.run(1.0)
    drift = np.linalg.norm(angular_momentum(sim.body, sim.state) - start)
    assert drift <= 1e-8 * np.linalg.norm(start)
    assert np.abs(sim.state.u).max() > 0.05  # it did turn (3 turns of a 0.1 m cube)


@pytest.mark.slow
def test_a_spinning_body_never_gains_energy_under_backward_euler():
    """Backward Euler is dissipative: kinetic + stored energy of a free body may only fall,
    step by step; the account (work, dissipation, numerical terms) must still close."""
    sim = spinning("implicit", energy=True)
    records = sim.run(0.3)
    held = np.array([e["kinetic"] + e["stored"] for e in records.energy])
    assert np.diff(held).max() <= 1e-12 * held[0]
    assert held[-1] < held[0]
    assert sim.account.balance_error() <= 1e-9


@pytest.mark.slow
def test_newton_steps_of_the_trapezoid_keep_angular_momentum_and_bound_the_energy_error():
    """The trapezoid on w = (v_n + v_n+1) / 2 with forces at u_n + dt w / 2 is the implicit
    midpoint rule, which keeps every quadratic invariant exactly once its step equations hold
    (Newton to NEWTON_RTOL): angular momentum (and the elements' forces carry no torque),
    so it must stay to round-off, 1e-12 of |L|, over 1000 steps (3 turns of a free 3x3x3-node
    cube about a tilted axis). Kinetic plus stored energy is not quadratic in u for
    corotational elements (the rotation is), so the rule does not keep it exactly (the 1e-8
    the issue asks for is not the midpoint rule's): it is symplectic, so the error stays
    bounded and second order in dt, the largest over the run at dt = 2e-3 s about 4x that at
    1e-3 s (measured 8.5e-4 and 2.0e-4 of the energy), which is asserted (3 to 5)."""
    mesh = meshgen.box((0.1, 0.1, 0.1), (3, 3, 3), origin=(-0.05, -0.05, -0.05))
    body = Body(
        mesh=mesh, material=Elastic(E_MODULUS, NU), density=DENSITY, kinematics="corotational"
    )
    M = body.mass_matrix()

    def energy(state: State) -> float:
        return 0.5 * state.v @ (M @ state.v) + sum(stored_energies(body, state).values())

    largest = {}
    for dt in (1e-3, 2e-3):
        sim = Simulation(body, dt=dt, integrator=Implicit(theta=0.5, rotations="newton"))
        v = np.cross([3.0, 5.0, 20.0], mesh.points).ravel()  # [rad/s] x [m]
        sim.state = sim.state.evolve(v=v, w=v.copy())
        start, held = angular_momentum(body, sim.state), energy(sim.state)
        energies: list[float] = []
        sim.run(1.0, observe=lambda state, out=energies: out.append(energy(state)))
        largest[dt] = np.abs(np.array(energies) - held).max() / held
        if dt == 1e-3:
            assert sim.state.step == 1000
            drift = np.linalg.norm(angular_momentum(body, sim.state) - start)
            assert drift <= 1e-12 * np.linalg.norm(start)
            assert np.abs(sim.state.u).max() > 0.05  # it did turn
    assert 3.0 <= largest[2e-3] / largest[1e-3] <= 5.0


# 3. A spinning disk's centrifugal stretch ------------------------------------------------


def spinning_disk_displacement(
    r: np.ndarray, omega: float, b: float, E: float, nu: float, rho: float
) -> np.ndarray:
    """Radial displacement of a free solid disk of radius b spinning at omega (plane
    stress), Timoshenko & Goodier, Theory of Elasticity:
    u(r) = (1 - nu) rho w^2 r ((3 + nu) b^2 - (1 + nu) r^2) / (8 E)."""
    return (1 - nu) * rho * omega**2 * r * ((3 + nu) * b**2 - (1 + nu) * r**2) / (8 * E)


def spin_rate(body: Body, state: State) -> float:
    """A 2D body's angular velocity about the origin [rad/s]: L_z / I, with L_z the sum of
    x_a p_a,y - y_a p_a,x (p = M v) and I = x^T M x."""
    x = state.positions(body)
    p = (body.mass_matrix() @ state.v).reshape(x.shape)
    inertia = float(x.ravel() @ (body.mass_matrix() @ x.ravel()))
    return float(np.sum(x[:, 0] * p[:, 1] - x[:, 1] * p[:, 0])) / inertia


def test_a_spinning_disk_settles_to_the_centrifugal_stretch_of_timoshenko_and_goodier():
    """Spun up from rest shape at 20 rad/s (edge strain about 0.7 %), a Kelvin-Voigt disk
    breathes, the dashpot damps it, and it settles to the closed form's radial stretch,
    measured in the co-rotating frame (|x| - |X|, the disk spins about its centre) with the
    angular velocity L / I the body ends with."""
    b, nu = 0.1, 0.3
    mesh = meshgen.disk(b, 6)
    breathing = 2.05 * np.sqrt(E_MODULUS / DENSITY) / b  # [rad/s], the disk's first mode
    body = Body(
        mesh=mesh,
        material=KelvinVoigt(E_MODULUS, 1.4 * E_MODULUS / breathing, nu),
        density=DENSITY,
        thickness=0.01,
        plane="stress",
        kinematics="corotational",
    )
    sim = Simulation(body, dt=1e-3, integrator="trapezoid")
    X = mesh.points
    v = (20.0 * np.stack([-X[:, 1], X[:, 0]], axis=1)).ravel()
    sim.state = sim.state.evolve(v=v, w=v.copy())
    sim.run(0.3)
    x = sim.state.positions(body)
    omega = spin_rate(body, sim.state)
    radius = np.linalg.norm(X, axis=1)
    radial = np.linalg.norm(x, axis=1) - radius
    expected = spinning_disk_displacement(radius, omega, b, E_MODULUS, nu, DENSITY)
    edge = np.isclose(radius, b)
    assert radial[edge].mean() == pytest.approx(expected[edge].mean(), rel=0.02)
    assert np.abs(radial - expected).max() <= 0.02 * expected[edge].mean()
    assert omega == pytest.approx(20.0, rel=0.02)


def test_the_dashpot_of_a_stretched_body_feels_no_rigid_spin():
    """v = W x (W skew) is rigid motion whatever the shape: no strain rate, no dashpot
    stress (the rate of R^T x - X is R^T v + R'^T x, zero for x = Q(t) x0)."""
    body = small_2d("corotational", KelvinVoigt(E_MODULUS, 100.0, NU))
    stretch = np.diag([1.2, 1.0])
    u = mapped(body.mesh, stretch)
    x = body.mesh.points @ stretch.T
    spin = (x @ np.array([[0.0, -1.0], [1.0, 0.0]]).T).ravel()  # 1 rad/s about the origin
    state = State.rest(body).evolve(u=u, v=spin, w=spin)
    dashpot = next(term for term in body.terms if term.source == "w")
    stress = outputs.term_stress(body, dashpot, state)
    assert np.abs(stress).max() <= 1e-9 * 100.0


# 4. A relaxed Maxwell body turned rigidly --------------------------------------------------


@pytest.mark.parametrize("volumetric", ["standard", "averaged"])
def test_a_relaxed_maxwell_body_turned_rigidly_keeps_no_stress_and_its_shape(volumetric):
    """A Maxwell block stretched 20 % and held for 7 relaxation times has almost no stress
    and a new rest shape; turning that shape rigidly by 90 degrees (every node prescribed,
    x = Q(t)(x0 - c) + c) strains no element, so the stress stays the relaxed one and the
    released block keeps its turned shape (also with the lambda channel's memory averaged at
    the nodes, `softmj.core.corotation_volumetric`)."""
    tau = 0.05
    mesh = meshgen.rectangle(0.2, 0.1, 9, 5, diagonal="alternating")
    body = Body(
        mesh=mesh,
        material=Maxwell(E_MODULUS, E_MODULUS * tau, NU),
        density=DENSITY,
        thickness=0.01,
        kinematics="corotational",
        volumetric=volumetric,
    )
    sim = Simulation(body, dt=2e-3)
    X = mesh.points
    sim.fix("left", np.flatnonzero(np.isclose(X[:, 0], 0.0)))
    sim.prescribe(
        "pull", np.flatnonzero(np.isclose(X[:, 0], 0.2)), ([0.0, 0.1], [[0.0, 0.0], [0.04, 0.01]])
    )
    sim.run(0.1)
    loaded = np.abs(outputs.element_stress(body, sim.state)).max()
    sim.run(0.45)
    relaxed = np.abs(outputs.element_stress(body, sim.state)).max()
    assert relaxed <= 2e-3 * loaded
    sim.release("left")
    sim.release("pull")
    shape = sim.state.positions(body)
    centre, start, duration = shape.mean(axis=0), sim.state.t, 0.02

    def turned(t: float) -> np.ndarray:
        Q = rotation(2, 0.5 * np.pi * np.clip((t - start) / duration, 0.0, 1.0))
        return (shape - centre) @ Q.T + centre - X

    sim.prescribe("turn", np.arange(mesh.n_nodes), turned)
    sim.run(start + duration)
    sim.release("turn")
    still = np.zeros(body.n_dofs)
    sim.state = sim.state.evolve(v=still, w=still.copy())
    assert np.abs(outputs.element_stress(body, sim.state)).max() <= relaxed + 2e-3 * loaded
    sim.run(sim.state.t + 0.05)
    final = sim.state.positions(body)

    def distances(x: np.ndarray) -> np.ndarray:
        return np.linalg.norm(x[:, None] - x[None], axis=2)

    assert np.abs(distances(final) - distances(shape)).max() <= 1e-3 * 0.2


# 5. Large-deflection cantilever ------------------------------------------------------------

#: Tip deflections of the elastica, a cantilever under a dead tip load P (vertical v and
#: horizontal shortening h over L), Mattiasson 1981 (Int. J. Numer. Meth. Eng. 17, 145),
#: agreeing with Bisshopp & Drucker 1945 (also reproduced by shooting on
#: EI theta'' = -P cos theta, theta(0) = 0, theta'(L) = 0).
ELASTICA = {1.0: (0.30172, 0.05643), 2.0: (0.49346, 0.16064), 5.0: (0.71379, 0.38763)}


def cantilever_deflections(
    loads: list[float], rotations: str = "lagged"
) -> dict[float, tuple[float, float]]:
    """Tip deflections (vertical, horizontal) / L of a 2D plane-stress cantilever at each
    PL^2/EI of `loads` (increasing): L/H = 25, 200 x 4 crossed squares (3200 triangles),
    nu = 0, clamped at x = 0, a vertical dead load on the tip nodes ramped slowly (PL^2/EI
    rises 0.05 per second against a first bending period of 5 s; a light dashpot), read at
    the tip's mid node. The P1 triangles are 3 % too stiff in bending on this mesh (its linear
    tip deflection is 0.97 of PL^3/3EI), the largest part of the difference to the tables.
    `rotations` is the implicit step's (`Implicit`)."""
    L, H, T, E = 1.0, 0.04, 0.01, 1e6
    EI = E * T * H**3 / 12
    first_mode = 3.516 * np.sqrt(EI / (1.0 * T * H * L**4))  # [rad/s], density 1
    mesh = meshgen.rectangle(L, H, 201, 5, diagonal="crossed", origin=(0.0, -H / 2))
    body = Body(
        mesh=mesh,
        material=KelvinVoigt(E, 0.6 * E / first_mode, 0.0),
        density=1.0,
        thickness=T,
        plane="stress",
        kinematics="corotational",
    )
    sim = Simulation(body, dt=0.2, integrator=Implicit(rotations=rotations))
    X = mesh.points
    sim.fix("clamp", np.flatnonzero(np.isclose(X[:, 0], 0.0)))
    tip = np.flatnonzero(np.isclose(X[:, 0], L))
    middle = tip[np.argmin(np.abs(X[tip, 1]))]
    rate = 0.05  # d(PL^2/EI)/dt [1/s]
    sim.add_load("tip", tip, lambda t: np.array([[0.0, -rate * t * EI / L**2 / tip.size]]))
    deflections = {}
    for load in loads:
        sim.run(load / rate)
        ux, uy = sim.state.u.reshape(-1, 2)[middle]
        deflections[load] = (-uy / L, -ux / L)
    return deflections


@pytest.mark.slow
def test_a_cantilever_under_a_dead_tip_load_follows_the_elastica():
    """At PL^2/EI = 1 and 2 the tip is within 3 % (vertical) and 6 % (horizontal) of the
    elastica tables (measured -2.8 % / -5.8 % and -1.9 % / -4.3 %)."""
    for load, (vertical, horizontal) in cantilever_deflections([1.0, 2.0]).items():
        assert vertical == pytest.approx(ELASTICA[load][0], rel=0.03)
        assert horizontal == pytest.approx(ELASTICA[load][1], rel=0.06)


@pytest.mark.slow
def test_a_cantilever_under_a_dead_tip_load_follows_the_elastica_to_five():
    """At PL^2/EI = 5 the tip is within 3 % (vertical) and 6 % (horizontal) of the elastica
    table with Newton rotations at dt = 0.2 s (measured -0.7 % / -2.2 %, as lagged rotations
    reach only at dt = 0.02 s: at 0.2 s they flail past PL^2/EI = 2.5, v/L 0.849 at 5, and
    settled sweeps, with no geometric stiffness, stop converging near 2.6)."""
    vertical, horizontal = cantilever_deflections([5.0], "newton")[5.0]
    assert vertical == pytest.approx(ELASTICA[5.0][0], rel=0.03)
    assert horizontal == pytest.approx(ELASTICA[5.0][1], rel=0.06)


def test_a_quasi_static_cantilever_settles_under_a_moderate_tip_load():
    """With inertia=False one step is the static solve. A cantilever (1 x 0.1 m, 40 x 4
    crossed squares, nu = 0) under 0.3 N at its tip (PL^2/EI = 0.36) must settle in one
    Newton step to the static corotational equilibrium that `solve_static` finds by its own
    fixed-point iteration (to 1e-9 of L), within 10 % of PL^3/3EI (the P1 mesh is a few %
    stiff, the elastica 1-2 % short of beam theory here), where one lagged step is one
    linear solve with the rest's rotations and is not that equilibrium (off by more than
    1e-4 of L)."""
    L, H, T, E = 1.0, 0.1, 0.01, 1e6
    mesh = meshgen.rectangle(L, H, 41, 5, diagonal="crossed")
    body = Body(
        mesh=mesh,
        material=Elastic(E, 0.0),
        density=1.0,
        thickness=T,
        plane="stress",
        kinematics="corotational",
    )
    tip = np.flatnonzero(np.isclose(mesh.points[:, 0], L))
    steps = {}
    for rotations in ("newton", "lagged"):
        sim = Simulation(body, dt=1.0, inertia=False, integrator=Implicit(rotations=rotations))
        sim.fix("clamp", np.flatnonzero(np.isclose(mesh.points[:, 0], 0.0)))
        sim.add_load("tip", tip, np.array([[0.0, -0.3 / tip.size]]))
        sim.step()
        steps[rotations] = sim.state.u
    static = solve_static(sim.problem).u
    assert np.abs(steps["newton"] - static).max() <= 1e-9 * L
    assert np.abs(steps["lagged"] - static).max() > 1e-4 * L
    beam_theory = 0.3 * L**3 / (3 * E * T * H**3 / 12)
    deflection = -steps["newton"].reshape(-1, 2)[tip, 1].mean()
    assert deflection == pytest.approx(beam_theory, rel=0.1)


# 7. Crushing and release ---------------------------------------------------------------------


def crushed_and_released(kinematics: str) -> tuple[int, Simulation]:
    """A Kelvin-Voigt square (0.1 m, 10 x 10 squares) between a fixed bottom plate and a top
    plate that sticks to it and crushes it to 30 % of its height in 0.5 s, held 0.1 s,
    then lifted off: the most elements inverted at any step, and the simulation 0.4 s after."""
    mesh = meshgen.rectangle(0.1, 0.1, 11, 11, diagonal="alternating")
    body = Body(
        mesh=mesh,
        material=KelvinVoigt(E_MODULUS, 0.05 * E_MODULUS, NU),
        density=DENSITY,
        thickness=0.01,
        kinematics=kinematics,
    )
    sim = Simulation(body, dt=2e-3)
    X = mesh.points
    sim.fix("bottom", np.flatnonzero(np.isclose(X[:, 1], 0.0)))
    sim.prescribe(
        "plate", np.flatnonzero(np.isclose(X[:, 1], 0.1)), ([0.0, 0.5], [[0.0, 0.0], [0.0, -0.07]])
    )
    worst = 0

    def count(state: State) -> None:
        nonlocal worst
        worst = max(worst, int(np.sum(determinants(mesh, state.u) <= 0.0)))

    sim.run(0.6, observe=count)
    sim.release("plate")
    sim.run(1.0, observe=count)
    return worst, sim


@pytest.mark.slow
def test_a_block_crushed_to_70_percent_and_released_recovers_its_rest_shape():
    """After the release no element may stay inverted (det F > 0 from the nodes) and the
    block must be back at its rest shape to 0.1 % of its size. At the worst moment the
    sticking corners fold: 4 corotational elements are inverted (linear: none)."""
    worst, sim = crushed_and_released("corotational")
    assert np.all(determinants(sim.body.mesh, sim.state.u) > 0.0)
    assert np.abs(sim.state.u).max() <= 1e-3 * 0.1
    assert worst == 4
    assert crushed_and_released("linear")[0] == 0


def test_a_loaded_corotational_body_can_come_to_rest():
    """A small Kelvin-Voigt cantilever sags under gravity and settles: stepping on at rest
    must go on (the linear body does)."""
    mesh = meshgen.rectangle(0.2, 0.05, 9, 3)
    body = Body(
        mesh=mesh,
        material=KelvinVoigt(E_MODULUS, 2e3, NU),
        density=DENSITY,
        thickness=0.01,
        kinematics="corotational",
    )
    sim = Simulation(body, dt=1e-2, gravity=(0.0, -9.81))
    sim.fix("left", np.flatnonzero(np.isclose(mesh.points[:, 0], 0.0)))
    sim.run(5.0)
    assert np.abs(sim.state.v).max() <= 1e-6


# 6. Patch tests in rotated frames ---------------------------------------------------------

STRAINS = {
    2: np.array([[0.02, 0.005], [0.005, -0.01]]),
    3: np.array([[0.02, 0.005, -0.003], [0.005, -0.01, 0.004], [-0.003, 0.004, 0.015]]),
}


def hooke_voigt(strain: np.ndarray, E: float, nu: float) -> np.ndarray:
    """Hooke's law sigma = lam tr(e) I + 2 mu e in Voigt order (xx, yy, xy) or (xx, yy, zz,
    yz, zx, xy): the stress of a uniform small strain (plane strain in 2D)."""
    lam, mu = lame_pair(E, nu)
    sigma = lam * np.trace(strain) * np.eye(len(strain)) + 2 * mu * strain
    if len(strain) == 2:
        return np.array([sigma[0, 0], sigma[1, 1], sigma[0, 1]])
    return np.array([sigma[0, 0], sigma[1, 1], sigma[2, 2], sigma[1, 2], sigma[2, 0], sigma[0, 1]])


@pytest.mark.parametrize("dim", sorted(BODIES))
def test_a_uniform_strain_on_a_rotation_gives_the_unrotated_stress_and_turned_forces(dim):
    """x = Q (I + e) X: each element's polar rotation is Q and its stretch I + e, so its
    stress (in its frame) is Hooke's law of e, and the nodal forces are Q times those of
    x = (I + e) X (zero at interior nodes: the patch test)."""
    body = BODIES[dim]("corotational")
    d = body.dim
    strain = STRAINS[d]
    Q = rotation(d, np.radians(70.0), (1.0, 2.0, 2.0))
    stretch = np.eye(d) + strain
    unrotated = mapped(body.mesh, stretch)
    rotated = mapped(body.mesh, Q @ stretch, shift=np.full(d, -0.03))
    expected = hooke_voigt(strain, E_MODULUS, NU)
    for u in (unrotated, rotated):
        stress = outputs.element_stress(body, State.rest(body).evolve(u=u))
        np.testing.assert_allclose(
            stress,
            np.tile(expected, (body.mesh.n_cells, 1)),
            rtol=0,
            atol=1e-9 * np.abs(expected).max(),
        )
    plain = elastic_force(body, unrotated).reshape(-1, d)
    turned = elastic_force(body, rotated).reshape(-1, d)
    scale = np.abs(plain).max()
    np.testing.assert_allclose(turned, plain @ Q.T, rtol=0, atol=1e-9 * scale)
    points = body.mesh.points
    interior = np.all((points > points.min(0) + 1e-9) & (points < points.max(0) - 1e-9), axis=1)
    assert interior.any() and np.abs(plain[interior]).max() <= 1e-9 * scale


# Scene key --------------------------------------------------------------------------------

SCENE = """\
name = "turning"

[solver]
dt = 0.01
duration = 0.02

[[bodies]]
name = "slab"
density = 1000.0
thickness = 0.01
mesh = { generator = "rectangle", width = 0.3, height = 0.1, nx = 4, ny = 2 }
material = { preset = "Elastic", E = 1e5, nu = 0.3 }
kinematics = KINEMATICS
"""


def test_the_scene_key_builds_a_corotational_body_and_a_bad_value_names_the_key(tmp_path):
    path = tmp_path / "turning.toml"
    path.write_text(SCENE.replace("KINEMATICS", '"corotational"'))
    spec = load_scene(path)
    body = build(spec, assemble(spec, record=False)).bodies["slab"].body
    assert body.kinematics == "corotational"
    path.write_text(SCENE.replace("KINEMATICS", '"corotated"'))
    with pytest.raises(SceneError) as error:
        load_scene(path)
    message = str(error.value)
    assert message.startswith(f"{path}: bodies[0].kinematics: "), message
    assert "corotated" in message and "corotational" in message


def test_the_rotations_key_reaches_the_integrator(tmp_path):
    """solver.rotations = "settled" makes the body's integrator settle its rotations; a bad
    value, or the key with a non-implicit integrator, names the key."""
    lecture = Path(__file__).resolve().parent.parent / "examples" / "scenes" / "hirai_push.toml"
    base = lecture.read_text().replace("[solver]\n", '[solver]\nrotations = "settled"\n')
    scene_file = tmp_path / "s.toml"
    scene_file.write_text(base)
    spec = load_scene(scene_file)
    scene = build(spec, assemble(spec, record=False))
    (runtime,) = scene.bodies.values()
    assert runtime.sim.integrator.rotations == "settled"
    scene_file.write_text(base.replace('"settled"', '"fast"'))
    with pytest.raises(SceneError, match="solver.rotations"):
        load_scene(scene_file)
    explicit = base.replace('integrator = "implicit"', 'integrator = "rk4"')
    assert explicit != base
    scene_file.write_text(explicit)
    with pytest.raises(SceneError, match="solver.rotations: is for the implicit integrators"):
        load_scene(scene_file)


@pytest.mark.parametrize("integrator", ["rk4", "symplectic_euler", "radau", "exponential"])
def test_a_corotational_body_refuses_the_integrators_that_step_linear_matrices(integrator):
    """Only the implicit steps turn the elements: any other integrator would step the
    linear matrices of a body declared corotational, so it is refused by name."""
    body = small_2d("corotational", Elastic(E_MODULUS, NU))
    with pytest.raises(SolverError, match=f"not '{integrator}"):
        Simulation(body, dt=1e-3, integrator=integrator)
