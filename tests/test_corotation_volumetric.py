"""The "averaged" option on corotational bodies (`softmj.core.corotation_volumetric`).

Expected values come from rigid motion (no strain: no force, no energy), uniform strains (the
patch test: the standard corotational element's forces), the already verified linear averaged
body (`tests/test_locking.py`: Cook's membrane, Lamé's tube), to which a corotational body
must reduce at small displacement with a difference that shrinks in proportion to the load,
finite differences of the stored energy (the force is its exact gradient), and conservation of
volume, energy and angular momentum.
"""

from __future__ import annotations

import numpy as np
import pytest

from softmj.bench import volumetric as bench_volumetric
from softmj.core import meshgen
from softmj.core.body import Body
from softmj.core.corotation_volumetric import lambda_matrix_data
from softmj.core.energy import EnergyAccount, stored_energies
from softmj.core.integrators.corotational import TurnedMatrix, element_pass
from softmj.core.integrators.implicit import Implicit
from softmj.core.mesh import Mesh
from softmj.core.problem import State
from softmj.core.rheology import Elastic, Maxwell
from softmj.core.simulation import Simulation
from softmj.errors import MaterialError, SolverError
from tests.test_locking import (
    COOK_E,
    COOK_NU,
    PATCH_MESHES,
    TUBE_E,
    TUBE_NU,
    bore_displacement,
    cook_membrane,
    lame_tube_bore,
    quarter_tube,
    solve_static,
    tube_loads,
    two_regions,
)

E_MODULUS, DENSITY = 1e5, 1000.0


def rotation(dim: int, degrees: float) -> np.ndarray:
    """The rotation by `degrees` in the x-y plane (about z in 3D)."""
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    Q = np.eye(dim)
    Q[:2, :2] = [[c, -s], [s, c]]
    return Q


def averaged(mesh: Mesh, nu: float, kinematics: str = "corotational", **extra) -> Body:
    return Body(
        mesh=mesh,
        material=extra.pop("material", Elastic(E_MODULUS, nu)),
        density=DENSITY,
        kinematics=kinematics,
        volumetric=extra.pop("volumetric", "averaged"),
        **extra,
    )


def spring_force(body: Body, u: np.ndarray) -> np.ndarray:
    """The springs' internal force (n_dofs,) of a corotational body at u (no rate, no memory)."""
    cells = body.mesh.n_cells
    no_pairs, no_stress = np.zeros((cells, 2)), np.zeros((cells, body.n_strain))
    return element_pass(body, u, u, None, 1.0, no_pairs, no_stress)[2]


def stored(body: Body, u: np.ndarray) -> float:
    return sum(stored_energies(body, State.rest(body).evolve(u=u)).values())


def moved(mesh: Mesh, F: np.ndarray, shift: float = 0.0) -> np.ndarray:
    """The displacement (n_dofs,) taking every node X to F X + shift."""
    return (mesh.points @ F.T + shift - mesh.points).ravel()


def static_corotational(body: Body, fixed: np.ndarray, force: np.ndarray) -> np.ndarray:
    """The corotational static equilibrium u (n_dofs,) under nodal forces with the DOFs
    `fixed` held at 0 (`softmj.core.statics`, by way of `Simulation.equilibrium`)."""
    sim = Simulation(body, dt=1.0)
    d = body.dim
    for component in range(d):
        nodes = fixed[fixed % d == component] // d
        if nodes.size:
            sim.fix(f"c{component}", nodes, components=[component])
    nodal = force.reshape(-1, d)
    loaded = np.flatnonzero(np.abs(nodal).max(axis=1) > 0.0)
    sim.add_load("load", loaded, nodal[loaded])
    return sim.equilibrium().u


# --- rigid motion and uniform strain ----------------------------------------------------------


@pytest.mark.parametrize("name", PATCH_MESHES)
@pytest.mark.parametrize("degrees", [90, 180])
def test_a_rigid_rotation_of_a_free_averaged_body_costs_no_force_and_no_energy(name, degrees):
    """x = Q X + c: no element strains, so no force and no stored energy (round-off of a
    unit strain's), where the linear averaged body stores the volume change of Q - I."""
    mesh = PATCH_MESHES[name]()
    body = averaged(mesh, 0.4999)
    u = moved(mesh, rotation(mesh.dim, degrees), shift=0.05)
    size = float(np.ptp(mesh.points, axis=0).max())
    lam = E_MODULUS * 0.4999 / (1.4999 * (1 - 2 * 0.4999))
    volume = float(body.volumes.sum())
    assert np.abs(spring_force(body, u)).max() <= 1e-12 * lam * volume / size
    assert abs(stored(body, u)) <= 1e-12 * lam * volume
    linear = averaged(mesh, 0.4999, kinematics="linear")
    # tr(Q - I) = 2 (cos a - 1): the linear channel stores 0.5 lam tr^2 per unit volume
    inflation = 0.5 * lam * (2 * (np.cos(np.radians(degrees)) - 1)) ** 2 * volume
    assert 0.5 * u @ (linear.matrix(linear.spring_data) @ u) >= inflation


@pytest.mark.parametrize("regions", ["one", "two"])
@pytest.mark.parametrize("name", PATCH_MESHES)
def test_patch_test_in_a_rotated_frame(name, regions):
    """x = Q (I + A) X + c, a uniform strain turned by 120 degrees: every element has the
    same co-rotated strain, so every node's averaged trace is that of the elements and the
    forces are the standard corotational element's, which vanish inside the patch."""
    mesh = PATCH_MESHES[name]()
    if regions == "two":
        mesh = two_regions(mesh)
    rng = np.random.default_rng(11)
    A = rng.uniform(-0.05, 0.05, (mesh.dim, mesh.dim)) + 0.1 * np.eye(mesh.dim)
    u = moved(mesh, rotation(mesh.dim, 120.0) @ (np.eye(mesh.dim) + A), shift=0.02)
    material = {r: Elastic(E_MODULUS, 0.49) for r in np.unique(mesh.regions).tolist()}
    body = averaged(mesh, 0.49, material=material)
    standard = averaged(mesh, 0.49, material=material, volumetric="standard")
    force, expected = spring_force(body, u), spring_force(standard, u)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(force, expected, atol=1e-12 * scale)
    lower, upper = mesh.points.min(axis=0), mesh.points.max(axis=0)
    inside = np.all((mesh.points > lower + 1e-9) & (mesh.points < upper - 1e-9), axis=1)
    assert np.abs(force.reshape(-1, mesh.dim)[inside]).max() <= 1e-12 * scale


@pytest.mark.parametrize("name", PATCH_MESHES)
def test_the_force_is_the_gradient_of_the_stored_energy(name):
    """A large random deformation, turned by 40 degrees: the directional derivative of the
    averaged stored energy (`energy.stored_energies`, from the nodal traces) by central
    differences is the force's work on the direction (the trace's derivative is exactly
    tr(B) R^T, module docstring)."""
    mesh = PATCH_MESHES[name]()
    body = averaged(mesh, 0.49)
    rng = np.random.default_rng(5)
    Q = rotation(mesh.dim, 40.0)
    u0 = rng.uniform(-0.005, 0.005, (mesh.n_nodes, mesh.dim))
    u = moved(mesh, Q) + (u0 @ Q.T).ravel()
    direction = rng.normal(size=mesh.n_dofs)
    h = 1e-7
    slope = (stored(body, u + h * direction) - stored(body, u - h * direction)) / (2 * h)
    assert slope == pytest.approx(spring_force(body, u) @ direction, rel=1e-6)


# --- small displacements: the linear averaged body ---------------------------------------------


def test_small_displacements_give_the_linear_averaged_forces_to_first_order():
    """At u = a u0 the corotational force differs from K_avg u by the elements' rotations
    times their strains, O(a^2): relative to the force, O(a). Ten times less load, ten
    times closer (measured ratio about 10)."""
    mesh = PATCH_MESHES["tetrahedra"]()
    body, linear = averaged(mesh, 0.49), averaged(mesh, 0.49, kinematics="linear")
    u0 = np.random.default_rng(2).normal(size=mesh.n_dofs)
    K = linear.matrix(linear.spring_data)
    differences = []
    for a in (1e-6, 1e-7):
        force = spring_force(body, a * u0)
        differences.append(np.abs(force - K @ (a * u0)).max() / np.abs(force).max())
    assert differences[0] < 1e-3
    assert differences[0] / differences[1] == pytest.approx(10.0, rel=0.3)


def test_the_step_matrix_at_rest_is_the_linear_averaged_one():
    """At R = I, G' = G: the pass's matrix of pairs [lam, mu] is lam J_lam_avg + mu J_mu of
    the linear averaged body (`softmj.core.volumetric`), to round-off."""
    mesh = two_regions(PATCH_MESHES["tetrahedra"]())
    material = {0: Elastic(E_MODULUS, 0.49), 1: Elastic(3 * E_MODULUS, 0.3)}
    body = averaged(mesh, 0.49, material=material)
    linear = averaged(mesh, 0.49, material=material, kinematics="linear")
    cells = mesh.n_cells
    pairs = np.where(mesh.regions[:, None] == 0, [[3.0, 5.0]], [[7.0, 2.0]])
    rest = np.broadcast_to(np.eye(3), (cells, 3, 3))
    S = TurnedMatrix(body, rest, pairs, None)
    expected = 3.0 * linear.J_lam[0] + 5.0 * linear.J_mu[0]
    expected = expected + 7.0 * linear.J_lam[1] + 2.0 * linear.J_mu[1]
    np.testing.assert_allclose(S.tocsr().data, expected, atol=1e-13 * np.abs(expected).max())
    x = np.random.default_rng(3).standard_normal(mesh.n_dofs)  # its products, element-wise
    product = linear.matrix(expected) @ x
    np.testing.assert_allclose(S @ x, product, atol=1e-13 * np.abs(product).max())


def test_a_quasi_static_step_from_rest_is_the_linear_averaged_static_solve():
    """Inertia off, one lagged step from rest takes the rest's rotations (R = I), so it is
    the linear averaged body's K_avg u = f to the solver's tolerance (RTOL = 1e-10)."""
    mesh, left, right, force = cook_membrane(8, "other", total=1.0)
    body = Body(
        mesh=mesh,
        material=Elastic(COOK_E, COOK_NU),
        density=1.0,
        kinematics="corotational",
        volumetric="averaged",
    )
    linear = Body(mesh=mesh, material=Elastic(COOK_E, COOK_NU), density=1.0, volumetric="averaged")
    fixed = np.concatenate([2 * left, 2 * left + 1])
    expected = solve_static(linear, fixed, force)
    sim = Simulation(body, dt=1.0, inertia=False)
    sim.fix("left", left)
    sim.add_load("shear", right, force.reshape(-1, 2)[right])
    sim.step()
    np.testing.assert_allclose(sim.state.u, expected, atol=1e-8 * np.abs(expected).max())


@pytest.mark.parametrize("total", [0.1, 1.0])
def test_cook_membrane_corotational_averaged_is_the_linear_averaged_at_small_load(total):
    """E = 250, nu = 0.4999, plane strain, 32 x 32: the corotational static equilibrium of the
    averaged body is the linear averaged one (5.6 % below the mesh-converged 7.77 per 100 N,
    `tests/test_locking.py`) within the small-strain difference, which is proportional to
    the load (tip rotation about 1.5e-3 at 1 N: measured relative differences 1.5e-4 at
    0.1 N and 1.5e-3 at 1 N); the standard corotational element locks as the linear one
    does (measured: 31 % of the averaged deflection)."""
    mesh, left, right, force = cook_membrane(32, "other", total=total)
    fixed = np.concatenate([2 * left, 2 * left + 1])
    tip = 2 * right[-1] + 1
    linear = Body(mesh=mesh, material=Elastic(COOK_E, COOK_NU), density=1.0, volumetric="averaged")
    expected = solve_static(linear, fixed, force)[tip]
    corotational = averaged(mesh, COOK_NU, material=Elastic(COOK_E, COOK_NU))
    deflection = static_corotational(corotational, fixed, force)[tip]
    assert deflection == pytest.approx(expected, rel=5e-3 * total)
    assert abs(deflection / expected - 1.0) > 1e-4 * total  # the difference is there
    locked = averaged(mesh, COOK_NU, material=Elastic(COOK_E, COOK_NU), volumetric="standard")
    assert static_corotational(locked, fixed, force)[tip] < 0.4 * expected


def test_thick_tube_at_nu_0499_corotational_averaged_matches_lame():
    """The 3D tube of `tests/test_locking.py` (bore strain 2e-3) in corotational form: the
    linear averaged result to the small-strain difference (measured 9e-7) and Lamé's closed
    form to 1.5 % (measured 0.8 % low, as the linear averaged tube)."""
    counts = (9, 25, 2)
    mesh = quarter_tube(counts)
    bore, force, fixed = tube_loads(mesh)
    material = Elastic(TUBE_E, TUBE_NU)
    linear = Body(mesh=mesh, material=material, density=1.0, volumetric="averaged")
    expected = bore_displacement(mesh, bore, solve_static(linear, fixed, force))
    body = averaged(mesh, TUBE_NU, material=material)
    radial = bore_displacement(mesh, bore, static_corotational(body, fixed, force))
    assert radial == pytest.approx(expected, rel=1e-4)
    assert radial == pytest.approx(lame_tube_bore(), rel=0.015)


# --- dynamics ------------------------------------------------------------------------------


def spinning_cube(nu: float, kinematics: str, rotations: str = "lagged", theta: float = 1.0):
    """A free 4 x 4 x 4-node cube (0.1 m) spinning about z at 2 pi rad/s (a quarter turn in
    0.25 s), with its energy account started there."""
    mesh = meshgen.box((0.1, 0.1, 0.1), (4, 4, 4), origin=(-0.05, -0.05, -0.05))
    body = averaged(mesh, nu, kinematics=kinematics)
    sim = Simulation(body, dt=2.5e-3, integrator=Implicit(theta, rotations=rotations), energy=True)
    v = np.cross([0.0, 0.0, 2 * np.pi], mesh.points).ravel()
    sim.state = sim.state.evolve(v=v, w=v.copy())
    sim.account = EnergyAccount.start(sim.problem, sim.state)
    return sim


def deformed_volume(mesh: Mesh, u: np.ndarray) -> float:
    x = mesh.points + u.reshape(mesh.points.shape)
    edges = x[mesh.cells][:, 1:] - x[mesh.cells][:, :1]
    return float(np.linalg.det(edges).sum() / 6.0)


def test_a_nearly_incompressible_cube_turned_90_degrees_keeps_its_volume():
    """nu = 0.4999, turned by about 90 degrees: its volume changes only by the centrifugal
    mean stress over the bulk modulus K, below rho omega^2 R^2 / K (R the half diagonal;
    measured 4e-8 against the bound 1.8e-6), and the energy account closes; the linear
    averaged body's elements read the turn as a volume change and the cube grows by more
    than half (measured 247 %, the issue's figure)."""
    sim = spinning_cube(0.4999, "corotational")
    mesh = sim.body.mesh
    sim.run(0.25)
    x = sim.state.positions(sim.body)
    corner = np.argmax(mesh.points.sum(axis=1))
    turn = np.degrees(np.arctan2(x[corner, 1], x[corner, 0]) - np.pi / 4)
    assert 85.0 < turn < 90.0  # measured 88.9: backward Euler slows the spin a little
    bulk = E_MODULUS / (3 * (1 - 2 * 0.4999))
    bound = DENSITY * (2 * np.pi) ** 2 * 3 * 0.05**2 / bulk
    change = deformed_volume(mesh, sim.state.u) / deformed_volume(mesh, 0 * sim.state.u) - 1
    assert abs(change) <= bound
    assert sim.account.balance_error() <= 1e-9
    linear = spinning_cube(0.4999, "linear")
    linear.run(0.25)
    assert deformed_volume(mesh, linear.state.u) > 1.5 * deformed_volume(mesh, 0 * x.ravel())


def test_settled_rotations_under_the_trapezoid_keep_angular_momentum():
    """The settled trapezoid keeps angular momentum to its solves' tolerance
    (`test_corotational.py`); with the averaged channel's forces too (they carry no torque:
    each element's is its co-rotated stress turned back): 1e-10 a step over 40 steps (the
    conjugate gradients stop at 1e-10 of the step's own right-hand side; measured 2.4e-9)."""
    sim = spinning_cube(0.49, "corotational", rotations="settled", theta=0.5)

    def momentum() -> np.ndarray:
        x = sim.state.positions(sim.body)
        p = (sim.body.mass_matrix() @ sim.state.v).reshape(x.shape)
        return np.cross(x, p).sum(axis=0)

    start = momentum()
    sim.run(0.1)
    assert np.linalg.norm(momentum() - start) <= 40 * 1e-10 * np.linalg.norm(start)
    assert sim.account.balance_error() <= 1e-9


MAXWELL_PULL = 1e-3


def relaxation(kinematics: str, pull: float) -> np.ndarray:
    """The pulling force [N] on the top edge of a clamped 8 x 8 Maxwell plate (nu = 0.49,
    tau = 0.2 s) pulled up by `pull` [m] over 0.1 s and held 0.3 s, quasi-statically."""
    mesh = meshgen.rectangle(0.1, 0.1, 9, 9)
    material = Maxwell(E_MODULUS, 2e4, 0.49)
    body = averaged(mesh, 0.49, kinematics=kinematics, material=material, thickness=0.01)
    sim = Simulation(body, dt=0.01, inertia=False)
    y = mesh.points[:, 1]
    sim.fix("base", np.flatnonzero(np.isclose(y, 0.0)))
    top = np.flatnonzero(np.isclose(y, 0.1))
    sim.prescribe("pull", top, ([0.0, 0.1], [[0.0, 0.0], [0.0, pull]]))
    records = sim.run(0.4, record=("multipliers",))
    pulls = [m.get("pull", np.zeros(2 * top.size)) for m in records.fields["multipliers"]]
    return np.array([np.asarray(f).reshape(-1, 2)[:, 1].sum() for f in pulls])


def test_maxwell_memory_relaxes_as_the_linear_averaged_body_to_first_order():
    """The modes' memory in the elements' frames, its lambda channel averaged at the nodes:
    the relaxation history (which the linear averaged body follows to the closed form,
    `tests/test_locking.py`) is the linear one's, per unit pull, within a difference that
    falls tenfold with a tenfold smaller pull (measured 7.5e-3 of the peak at 1 % strain)."""
    differences = []
    for pull in (MAXWELL_PULL, 0.1 * MAXWELL_PULL):
        expected = relaxation("linear", pull)
        force = relaxation("corotational", pull)
        differences.append(np.abs(force - expected).max() / np.abs(expected).max())
    assert differences[0] < 1e-2
    assert differences[0] / differences[1] == pytest.approx(10.0, rel=0.3)


# --- what is refused ---------------------------------------------------------------------------


def test_nodal_with_corotational_kinematics_is_refused_with_the_reason():
    with pytest.raises(MaterialError, match=r"body 'dough': volumetric = 'nodal' .*frames"):
        Body(
            mesh=meshgen.rectangle(0.1, 0.1, 3, 3),
            material=Elastic(1e5, 0.45),
            density=1000.0,
            kinematics="corotational",
            volumetric="nodal",
            name="dough",
        )


def test_newton_rotations_are_refused_for_an_averaged_body():
    body = averaged(meshgen.rectangle(0.1, 0.1, 3, 3), 0.45, name="dough", thickness=0.01)
    with pytest.raises(SolverError, match=r"body 'dough': rotations = 'newton' .*'averaged'"):
        Simulation(body, dt=1e-3, integrator=Implicit(rotations="newton"))


def test_the_volumetric_bench_times_both_corotational_options():
    """`softmj bench volumetric`'s corotational figures on a tiny mesh: positive and finite."""
    mesh = meshgen.rectangle(0.1, 0.1, 5, 5, diagonal="other")
    for option in bench_volumetric.COROTATIONAL:
        assert 0.0 < bench_volumetric.measure_corotational(mesh, option, quick=True) < np.inf


@pytest.mark.parametrize("regions", ["one", "two"])
def test_the_lambda_matrix_is_the_turned_collection_built_node_by_node(regions):
    """lam G'^T diag(1 / V_n) G' at large random rotations, against G' built here as a dense
    loop over the (region, node) rows and their elements, V_e / (d + 1) R_e grad N_a at DOF
    (a, :) (not through `TraceAverage`)."""
    mesh = PATCH_MESHES["triangles"]()
    if regions == "two":
        mesh = two_regions(mesh)
    body = averaged(mesh, 0.49, material={r: Elastic(E_MODULUS, 0.49) for r in (0, 1)})
    u = np.random.default_rng(9).uniform(-0.05, 0.05, mesh.n_dofs)
    R = body.corotation.rotations(u)[0]
    lam = np.where(mesh.regions == 0, 3.0, 5.0)
    gradients = body.corotation.gradients
    expected = np.zeros((mesh.n_dofs, mesh.n_dofs))
    for region in np.unique(mesh.regions):
        for node in range(mesh.n_nodes):
            at = np.flatnonzero((mesh.cells == node).any(axis=1) & (mesh.regions == region))
            if not at.size:
                continue
            row = np.zeros(mesh.n_dofs)
            for cell in at:
                for a, corner in enumerate(mesh.cells[cell]):
                    row[2 * corner : 2 * corner + 2] += (
                        body.volumes[cell] / 3 * R[cell] @ (gradients[cell, a])
                    )
            expected += lam[at[0]] / (body.volumes[at].sum() / 3) * np.outer(row, row)
    actual = body.matrix(lambda_matrix_data(body, R, lam)).toarray()
    np.testing.assert_allclose(actual, expected, atol=1e-12 * np.abs(expected).max())
