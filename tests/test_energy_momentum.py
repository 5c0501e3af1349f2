"""The energy-momentum step of corotational bodies (`Implicit(theta=0.5,
rotations="energy-momentum")`, `softmj.core.integrators.corotational_conserving`), checked
against conservation laws: a free elastic body keeps kinetic + stored energy (the discrete
gradient's work is the change of stored energy, so the step keeps it up to the solve's
tolerance), linear momentum (internal forces sum to zero) and angular momentum (they carry no
torque, and the midpoint-velocity update keeps it); under gravity with a pinned node, energy
less gravity's work. Energies, momenta and deformation gradients are computed here from the
states, not by the code under test. Invalid combinations are refused by name.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softmj.core import meshgen
from softmj.core.body import Body
from softmj.core.energy import EnergyAccount, stored_energies
from softmj.core.integrators.implicit import Implicit
from softmj.core.problem import State
from softmj.core.rheology import Elastic, KelvinVoigt, Maxwell
from softmj.core.simulation import Simulation
from softmj.errors import SceneError, SolverError
from softmj.scene import load_scene

E_MODULUS, NU, DENSITY = 1e5, 0.3, 1000.0
SPIN = {2: 20.0, 3: (3.0, 5.0, 20.0)}  # [rad/s]


def body_of(dim: int, n: int = 3, material=None) -> Body:
    """A free 0.1 m elastic square (plane strain, n x n nodes) or cube (n x n x n), centred."""
    material = material or Elastic(E_MODULUS, NU)
    if dim == 2:
        mesh = meshgen.rectangle(0.1, 0.1, n, n, origin=(-0.05, -0.05))
        return Body(
            mesh=mesh, material=material, density=DENSITY, thickness=0.01, kinematics="corotational"
        )
    mesh = meshgen.box((0.1,) * 3, (n,) * 3, origin=(-0.05,) * 3)
    return Body(mesh=mesh, material=material, density=DENSITY, kinematics="corotational")


def spinning(body: Body, dt: float, rotations: str, energy: bool = False) -> Simulation:
    """The body stretched by 5 % along x (and squeezed 2.5 % along y), so that a good part of
    its energy is stored, and set spinning rigidly (v = omega x x) from there."""
    sim = Simulation(
        body, dt=dt, integrator=Implicit(theta=0.5, rotations=rotations), energy=energy
    )
    X = body.mesh.points
    x = X @ np.diag([1.05, 0.975, 1.0][: body.dim])
    if body.dim == 2:
        v = SPIN[2] * np.stack([-x[:, 1], x[:, 0]], axis=1)
    else:
        v = np.cross(SPIN[3], x)
    sim.state = sim.state.evolve(u=(x - X).ravel(), v=v.ravel(), w=v.ravel())
    if energy:
        sim.account = EnergyAccount.start(sim.problem, sim.state)
    return sim


def held(body: Body, state: State) -> float:
    """Kinetic (consistent mass) + stored energy [J]."""
    v = state.v
    return 0.5 * v @ (body.mass_matrix() @ v) + sum(stored_energies(body, state).values())


def momenta(body: Body, state: State) -> tuple[np.ndarray, np.ndarray]:
    """Linear momentum sum_a p_a and angular momentum sum_a x_a x p_a (p = M v)."""
    x = state.positions(body)
    p = (body.mass_matrix() @ state.v).reshape(x.shape)
    if body.dim == 2:
        return p.sum(axis=0), np.array([np.sum(x[:, 0] * p[:, 1] - x[:, 1] * p[:, 0])])
    return p.sum(axis=0), np.cross(x, p).sum(axis=0)


def energy_track(sim: Simulation, seconds: float) -> tuple[float, np.ndarray]:
    """The start's energy and the largest |E - E_0| / E_0 over a run of `seconds`."""
    start = held(sim.body, sim.state)
    energies: list[float] = []
    sim.run(seconds, observe=lambda state: energies.append(held(sim.body, state)))
    return start, np.abs(np.array(energies) - start).max() / start


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_a_spinning_strained_body_keeps_energy_and_momenta_over_1000_steps(dim):
    """1000 steps of 1 ms (3 turns) of a free strained body: kinetic + stored energy to 1e-8
    of itself (issue 13), linear momentum to round-off of the nodal momenta and angular
    momentum to 1e-12 of |L| (the step's equations hold to the residual's rounding floor,
    `corotational_newton.roundoff_size`, which the conservation follows: measured 1.5e-13
    in 2D, 8.5e-16 in 3D), where the
    midpoint rule of rotations="newton" is off in energy by more than 1e-5 within 100 steps
    (its second-order error, about 1e-4 there; the reason for this option)."""
    body = body_of(dim)
    sim = spinning(body, 1e-3, "energy-momentum")
    P0, L0 = momenta(body, sim.state)
    start, drift = energy_track(sim, 1.0)
    assert sim.state.step == 1000
    stored = sum(stored_energies(body, sim.state).values())
    assert stored >= 0.05 * start  # the energy is not only kinetic
    assert np.abs(sim.state.u).max() > 0.05  # it did turn
    assert drift <= 1e-8
    P, L = momenta(body, sim.state)
    nodal = np.abs(body.mass_matrix() @ sim.state.v).max()
    assert np.abs(P - P0).max() <= 1e-12 * nodal * body.mesh.n_nodes
    assert np.abs(L - L0).max() <= 1e-12 * np.linalg.norm(L0)
    midpoint = spinning(body, 1e-3, "newton")
    _, midpoint_drift = energy_track(midpoint, 0.1)
    assert midpoint_drift > 1e-5


@pytest.mark.parametrize("dim", [2, 3])
def test_steps_of_half_a_radian_converge_and_keep_the_energy_the_midpoint_rule_loses(dim):
    """At dt = 25 ms the body turns by 0.5 rad a step: Newton on the exact tangent still
    converges (quadratically: within 8 iterations a step, each an element pass) and the
    energy stays to 1e-10 over 20 steps, where the midpoint rule's changes by more than 1 %
    or its Newton iterations fail (unstable: 3D measured x290 in 10 steps)."""
    body = body_of(dim)
    sim = spinning(body, 0.025, "energy-momentum")
    integrator = sim.integrator
    iterations: list[int] = []

    def observe(state: State) -> None:
        iterations.append(integrator.kept_solver()[1].sweeps)  # Newton's element passes

    start = held(body, sim.state)
    L0 = momenta(body, sim.state)[1]
    sim.run(0.5, observe=observe)
    assert abs(held(body, sim.state) - start) <= 1e-10 * start
    assert np.abs(momenta(body, sim.state)[1] - L0).max() <= 1e-11 * np.linalg.norm(L0)
    assert max(iterations) <= 8
    midpoint = spinning(body, 0.025, "newton")
    try:
        _, midpoint_drift = energy_track(midpoint, 0.5)
    except SolverError:  # its tangent (at the shrunk midpoint) is not positive definite
        midpoint_drift = np.inf
    assert midpoint_drift > 1e-2


def test_the_energy_account_closes_with_no_numerical_energy():
    """With the account on, the springs' numerical energy of each step (their forces' work
    less the change of their stored energy, `spring_energies`) sums to round-off and the
    account closes."""
    body = body_of(3)
    sim = spinning(body, 1e-3, "energy-momentum", energy=True)
    start = held(body, sim.state)
    sim.run(0.05)
    assert abs(sum(sim.account.numerical.values())) <= 1e-10 * start
    assert sim.account.balance_error() <= 1e-9


def test_a_pinned_body_swinging_under_gravity_keeps_energy_less_gravitys_work():
    """A 2D bar pinned at one corner swings under gravity: the reaction does no work (the
    pin does not move), so kinetic + stored energy less the work of gravity, -m g . dx_c
    (mass-weighted centre), stays to 1e-8 of the kinetic energy it reaches."""
    mesh = meshgen.rectangle(0.2, 0.04, 6, 3, diagonal="alternating")
    body = Body(
        mesh=mesh,
        material=Elastic(2e4, NU),
        density=DENSITY,
        thickness=0.01,
        kinematics="corotational",
    )
    sim = Simulation(
        body,
        dt=2e-3,
        gravity=(0.0, -9.81),
        integrator=Implicit(theta=0.5, rotations="energy-momentum"),
    )
    sim.fix("pin", [0])
    m = body.node_masses

    def centre_height(state: State) -> float:
        return float(m @ state.positions(body)[:, 1] / m.sum())

    h0, mass = centre_height(sim.state), float(m.sum())
    balances, kinetic = [], []

    def observe(state: State) -> None:
        potential = mass * 9.81 * (centre_height(state) - h0)
        balances.append(held(body, state) + potential)
        kinetic.append(0.5 * state.v @ (body.mass_matrix() @ state.v))

    sim.run(0.4, observe=observe)
    assert max(kinetic) > 0.0
    assert np.abs(np.array(balances)).max() <= 1e-8 * max(kinetic)
    assert np.abs(sim.state.positions(body)[0] - mesh.points[0]).max() == 0.0


# Invalid combinations --------------------------------------------------------------------


@pytest.mark.parametrize("theta", [1.0, 0.75])
def test_energy_momentum_is_the_trapezoids_only(theta):
    with pytest.raises(SolverError, match=r"is the trapezoid's \(theta 0.5\)") as caught:
        Implicit(theta=theta, rotations="energy-momentum")
    assert repr(theta) in str(caught.value)


@pytest.mark.parametrize(
    "material",
    [Maxwell(E_MODULUS, 1e4, NU), KelvinVoigt(E_MODULUS, 1e2, NU)],
    ids=["maxwell", "kelvin-voigt"],
)
def test_a_body_with_memory_or_dashpots_is_refused_by_name(material):
    body = body_of(2, material=material)
    sim = spinning(body, 1e-3, "energy-momentum")
    with pytest.raises(SolverError, match="keeps the energy of elastic bodies") as caught:
        sim.step()
    assert repr(body.name) in str(caught.value) and "rotations='newton'" in str(caught.value)


def test_an_averaged_volumetric_body_is_refused():
    mesh = meshgen.rectangle(0.1, 0.1, 3, 3, origin=(-0.05, -0.05))
    body = Body(
        mesh=mesh,
        material=Elastic(E_MODULUS, 0.49),
        density=DENSITY,
        kinematics="corotational",
        volumetric="averaged",
    )
    sim = spinning(body, 1e-3, "energy-momentum")
    with pytest.raises(SolverError, match="volumetric = 'averaged'") as caught:
        sim.step()
    assert repr(body.name) in str(caught.value)


def test_a_quasi_static_body_is_refused():
    body = body_of(2)
    sim = Simulation(
        body, dt=1e-3, inertia=False, integrator=Implicit(theta=0.5, rotations="energy-momentum")
    )
    sim.fix("base", np.flatnonzero(body.mesh.points[:, 1] < -0.049))
    with pytest.raises(SolverError, match="needs inertia"):
        sim.step()


def test_a_body_with_inverted_elements_is_refused():
    """A body flipped through itself (x -> -x in 2D: det F = -1 everywhere) at a step's
    start: psi(C) cannot tell it from the rest shape."""
    body = body_of(2)
    sim = spinning(body, 1e-3, "energy-momentum")
    X = body.mesh.points
    sim.state = sim.state.evolve(u=(X * [-1.0, 1.0] - X).ravel())
    with pytest.raises(SolverError, match=f"{body.mesh.n_cells} elements are inverted"):
        sim.step()


def test_the_scene_key_needs_the_trapezoid(tmp_path):
    """solver.rotations = "energy-momentum" reaches the trapezoid and is refused, naming the
    key, with backward Euler."""
    lecture = Path(__file__).resolve().parent.parent / "examples" / "scenes" / "hirai_push.toml"
    base = lecture.read_text().replace("[solver]\n", '[solver]\nrotations = "energy-momentum"\n')
    scene_file = tmp_path / "s.toml"
    trapezoid = base.replace('integrator = "implicit"', 'integrator = "trapezoid"')
    assert trapezoid != base
    scene_file.write_text(trapezoid)
    assert load_scene(scene_file).solver.rotations == "energy-momentum"
    scene_file.write_text(base)
    with pytest.raises(SceneError, match="solver.rotations: 'energy-momentum' is the trapezoid"):
        load_scene(scene_file)
