"""The discrete gradient of the corotational element energy (`softmj.core.discrete_gradient`)
checked against what it is defined by: the stored energy the rest of the code reads off the
polar rotations (`stored_energies`), the derivative of psi(C) by central differences, the
work identity V (psi(C1) - psi(C0)) = sum_a f_a . (x1_a - x0_a) (Gonzalez 2000), zero net
force and torque, and the element force itself when the step does not move the element."""

from __future__ import annotations

import numpy as np
import pytest

from softmj.core import meshgen
from softmj.core.body import Body
from softmj.core.discrete_gradient import (
    algorithmic_stress,
    corner_forces,
    right_cauchy_green,
    step_matrices,
    stress_derivatives,
    stretch_energy,
)
from softmj.core.discrete_gradient_compiled import step_system
from softmj.core.energy import stored_energies
from softmj.core.integrators.corotational import element_pass
from softmj.core.problem import State
from softmj.core.rheology import Elastic

E_MODULUS, NU = 1e5, 0.3


def body_of(dim: int) -> Body:
    """A small elastic corotational slab (2D, plane strain) or box (3D)."""
    if dim == 2:
        mesh = meshgen.rectangle(0.2, 0.1, 4, 3, diagonal="alternating")
    else:
        mesh = meshgen.box((0.2, 0.1, 0.1), (3, 3, 2))
    return Body(
        mesh=mesh,
        material=Elastic(E_MODULUS, NU),
        density=1000.0,
        thickness=0.01,
        kinematics="corotational",
    )


def rotation(dim: int, angle: float) -> np.ndarray:
    """A rotation by `angle` [rad]: in the plane, or about the axis (1, 2, 3) (Rodrigues)."""
    c, s = np.cos(angle), np.sin(angle)
    if dim == 2:
        return np.array([[c, -s], [s, c]])
    k = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * cross + (1 - c) * cross @ cross


def deformed(body: Body, angle: float, strain: float, seed: int) -> np.ndarray:
    """A displacement (n_dofs,): every node turned by `angle` after a random nodal strain of
    about `strain` (every element keeps det F > 0)."""
    rng = np.random.default_rng(seed)
    X = body.mesh.points
    x = X + strain * 0.1 * rng.standard_normal(X.shape)
    return (x @ rotation(body.dim, angle).T - X).ravel()


def step_forces(body: Body, u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, ...]:
    """F0, F1, the per-element energies psi0, psi1 [Pa] and discrete-gradient corner forces."""
    pairs = body.element_constants.spring
    F0 = body.corotation.deformation_gradients(u0)
    F1 = body.corotation.deformation_gradients(u1)
    C0 = right_cauchy_green(F0)
    psi0, _ = stretch_energy(pairs, C0)
    stress = algorithmic_stress(pairs, C0, right_cauchy_green(F1), psi0)
    forces = corner_forces(body.corotation, body.volumes, F0, F1, stress.S)
    return F0, F1, psi0, stress.psi1, forces


@pytest.mark.parametrize("dim", [2, 3])
def test_psi_of_c_is_the_energy_of_the_corotated_strain(dim):
    """V psi(F^T F) summed is the springs' stored energy that `stored_energies` reads off the
    SVD rotations and the Voigt forms, for a turned and strained body."""
    body = body_of(dim)
    u = deformed(body, 1.3, 0.05, seed=1)
    C = right_cauchy_green(body.corotation.deformation_gradients(u))
    psi, _ = stretch_energy(body.element_constants.spring, C)
    expected = sum(stored_energies(body, State.rest(body).evolve(u=u)).values())
    assert float(body.volumes @ psi) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_dpsi_dc_is_the_derivative_of_psi(dim):
    """dpsi/dC : E against (psi(C + h E) - psi(C - h E)) / 2h for a random symmetric E
    (central differences: error O(h^2) ~ 1e-10 of the stress at h = 1e-5)."""
    body = body_of(dim)
    pairs = body.element_constants.spring
    C = right_cauchy_green(body.corotation.deformation_gradients(deformed(body, 0.4, 0.05, 2)))
    E = np.random.default_rng(3).standard_normal(C.shape)
    E = 0.5 * (E + np.swapaxes(E, 1, 2))
    h = 1e-5
    _, gradient = stretch_energy(pairs, C)
    differences = (stretch_energy(pairs, C + h * E)[0] - stretch_energy(pairs, C - h * E)[0]) / (
        2 * h
    )
    exact = np.einsum("eij,eij->e", gradient, E)
    assert np.abs(differences - exact).max() <= 1e-8 * np.abs(exact).max()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(
    "turn, strain", [(0.0, 0.05), (0.8, 0.05), (2.5, 0.2), (0.3, 1e-9)], ids=str
)
def test_the_work_of_the_discrete_gradient_is_the_change_of_energy(dim, turn, strain):
    """From a strained, turned state to another one turned by `turn` more and strained
    anew (the last case: by 1e-9, where the gap term is dropped): each element's forces do
    work V (psi1 - psi0) on its corners' motion, to round-off; they sum to zero and carry
    no torque about the origin at the midpoint positions."""
    body = body_of(dim)
    u0 = deformed(body, 0.5, 0.05, seed=4)
    X = body.mesh.points
    x0 = X + u0.reshape(X.shape)
    jiggle = strain * 0.1 * np.random.default_rng(5).standard_normal(X.shape)
    x1 = (x0 + jiggle) @ rotation(dim, turn).T
    u1 = (x1 - X).ravel()
    _, _, psi0, psi1, forces = step_forces(body, u0, u1)
    motion = body.corotation.gather(u1 - u0)
    work = np.einsum("ei,ei->e", forces, motion)
    size = E_MODULUS * body.volumes * 0.05  # an element's stress times a unit strain
    assert np.abs(work - body.volumes * (psi1 - psi0)).max() <= 1e-12 * size.max()
    d = body.dim
    per_corner = forces.reshape(forces.shape[0], -1, d)
    assert np.abs(per_corner.sum(axis=1)).max() <= 1e-12 * np.abs(per_corner).max()
    if d == 3:
        middle = body.corotation.gather(0.5 * (u0 + u1)) + body.corotation.rest
        torque = np.cross(middle.reshape(per_corner.shape), per_corner).sum(axis=1)
        assert np.abs(torque).max() <= 1e-12 * np.abs(per_corner).max()
    else:
        middle = (body.corotation.gather(0.5 * (u0 + u1)) + body.corotation.rest).reshape(
            per_corner.shape
        )
        torque = middle[..., 0] * per_corner[..., 1] - middle[..., 1] * per_corner[..., 0]
        assert np.abs(torque.sum(axis=1)).max() <= 1e-12 * np.abs(per_corner).max()


@pytest.mark.parametrize("dim", [2, 3])
def test_a_step_that_stays_puts_the_element_force(dim):
    """u1 = u0: dC = 0 and F_m = F, so the forces are the corotational element forces
    V R sigma g_a of the element pass (`softmj.core.integrators.corotational`), and a step
    that only turns the body rigidly (dC = 0 again) has forces of the same size, turned
    halfway (F_m = (I + Q) F / 2)."""
    body = body_of(dim)
    u0 = deformed(body, 0.7, 0.05, seed=6)
    *_, forces = step_forces(body, u0, u0)
    cells, n_strain = body.mesh.n_cells, body.n_strain
    no_pairs, no_stress = np.zeros((cells, 2)), np.zeros((cells, n_strain))
    expected = element_pass(body, u0, u0, None, 1.0, no_pairs, no_stress)[2]
    scale = np.abs(expected).max()
    assert np.abs(body.corotation.scatter(forces) - expected).max() <= 1e-10 * scale
    Q = rotation(dim, 0.6)
    X = body.mesh.points
    u1 = ((X + u0.reshape(X.shape)) @ Q.T - X).ravel()
    *_, turned = step_forces(body, u0, u1)
    half = (np.eye(dim) + Q) / 2
    d = body.dim
    expected_turned = forces.reshape(cells, -1, d) @ half.T
    assert np.abs(turned.reshape(cells, -1, d) - expected_turned).max() <= 1e-10 * scale


@pytest.mark.parametrize("dim", [2, 3])
def test_the_stress_derivative_is_that_of_two_dpsi_dc(dim):
    """DS(C)[E] against central differences of S = 2 dpsi/dC (`stretch_energy`), O(h^2)."""
    body = body_of(dim)
    pairs = body.element_constants.spring
    C = right_cauchy_green(body.corotation.deformation_gradients(deformed(body, 0.4, 0.1, 7)))
    E = np.random.default_rng(8).standard_normal((C.shape[0], 2) + C.shape[1:])
    E = 0.5 * (E + np.swapaxes(E, 2, 3))
    h = 1e-6
    exact = stress_derivatives(pairs, C, E)
    for k in range(2):
        up, down = (
            stretch_energy(pairs, C + h * E[:, k])[1],
            stretch_energy(pairs, C - h * E[:, k])[1],
        )
        differences = (up - down) / h  # of 2 dpsi/dC: 2 (up - down) / 2h
        assert np.abs(differences - exact[:, k]).max() <= 1e-6 * np.abs(exact[:, k]).max()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("turn", [0.05, 0.8])
@pytest.mark.parametrize("strain", [1e-3, 0.1])
def test_the_step_matrices_are_the_forces_derivative(dim, turn, strain):
    """`step_matrices` against central differences (h = 1e-7 m) of the discrete gradient's
    forces of one element in the end positions, for a small and a large change of strain
    (the gap term's derivative included) under a small and a large turn."""
    body = body_of(dim)
    u0 = deformed(body, 0.5, 0.05, seed=9)
    X = body.mesh.points
    jiggle = strain * 0.1 * np.random.default_rng(10).standard_normal(X.shape)
    u1 = ((X + u0.reshape(X.shape) + jiggle) @ rotation(dim, turn).T - X).ravel()
    F0, F1, psi0, _, _ = step_forces(body, u0, u1)
    pairs = body.element_constants.spring
    stress = algorithmic_stress(pairs, right_cauchy_green(F0), right_cauchy_green(F1), psi0)
    assert stress.kept.all()  # the gap term is there to be differentiated
    matrices = step_matrices(body.corotation.gradients, body.volumes, pairs, F0, F1, stress)
    h, cell = 1e-7, 0
    columns = []
    for dof in body.corotation.dofs[cell]:
        step = np.zeros(body.n_dofs)
        step[dof] = h
        up = step_forces(body, u0, u1 + step)[-1][cell]
        down = step_forces(body, u0, u1 - step)[-1][cell]
        columns.append((up - down) / (2 * h))
    differences = np.array(columns).T
    assert np.abs(differences - matrices[cell]).max() <= 1e-6 * np.abs(matrices[cell]).max()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("strain", [1e-9, 0.1])
def test_the_compiled_step_is_its_numpy_twin(dim, strain):
    """`discrete_gradient_compiled.step_system` against the numpy functions it compiles:
    the forces and the tangent's CSR data, with the gap term dropped (strain 1e-9) and kept
    (0.1), to round-off."""
    body = body_of(dim)
    u0 = deformed(body, 0.5, 0.05, seed=11)
    X = body.mesh.points
    jiggle = strain * 0.1 * np.random.default_rng(12).standard_normal(X.shape)
    u1 = ((X + u0.reshape(X.shape) + jiggle) @ rotation(dim, 0.3).T - X).ravel()
    F0, F1, psi0, _, per_element = step_forces(body, u0, u1)
    pairs = body.element_constants.spring
    C0 = right_cauchy_green(F0)
    stress = algorithmic_stress(pairs, C0, right_cauchy_green(F1), psi0)
    matrices = step_matrices(body.corotation.gradients, body.volumes, pairs, F0, F1, stress)
    corotation, pattern = body.corotation, body.pattern
    arguments = (corotation.rest, corotation.dofs, corotation.gradients, body.volumes, pairs)
    forces, data = step_system(
        *arguments, F0, C0, psi0, u1, True, 2.5, pattern.entry_slot, pattern.nnz
    )
    expected = corotation.scatter(per_element)
    assert np.abs(forces - expected).max() <= 1e-12 * np.abs(expected).max()
    expected_data = 2.5 * pattern.assemble(matrices)
    assert np.abs(data - expected_data).max() <= 1e-12 * np.abs(expected_data).max()
    alone, no_data = step_system(
        *arguments, F0, C0, psi0, u1, False, 0.0, pattern.entry_slot, pattern.nnz
    )
    assert np.array_equal(alone, forces) and no_data.size == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_at_rest_the_step_matrices_are_half_the_linear_stiffness(dim):
    """At rest (u0 = u1 = 0, off the origin so that F1 = I only to round-off and dC is
    rounding) f_alg(x0, x1), symmetric in its ends, has half the energy's Hessian as its
    derivative by x1: K / 2, the linear elements' stiffness (`Body.spring_data`); the
    rounding-level gap must not enter it (compiled and numpy alike)."""
    if dim == 2:
        mesh = meshgen.rectangle(0.06, 0.03, 7, 4, diagonal="alternating", origin=(-0.03, 0.01))
    else:
        mesh = meshgen.box((0.06, 0.03, 0.03), (4, 3, 3), origin=(-0.03, 0.01, 0.2))
    body = Body(
        mesh=mesh,
        material=Elastic(7e4, 0.45),
        density=1000.0,
        thickness=0.02,
        kinematics="corotational",
    )
    rest = np.zeros(body.n_dofs)
    F0, F1, psi0, _, _ = step_forces(body, rest, rest)
    pairs, corotation, pattern = body.element_constants.spring, body.corotation, body.pattern
    C0 = right_cauchy_green(F0)
    _, data = step_system(
        corotation.rest, corotation.dofs, corotation.gradients, body.volumes, pairs,
        F0, C0, psi0, rest, True, 1.0, pattern.entry_slot, pattern.nnz,
    )  # fmt: skip
    expected = 0.5 * body.spring_data
    assert np.abs(data - expected).max() <= 1e-12 * np.abs(expected).max()
    stress = algorithmic_stress(pairs, C0, right_cauchy_green(F1), psi0)
    matrices = step_matrices(corotation.gradients, body.volumes, pairs, F0, F1, stress)
    assert np.abs(pattern.assemble(matrices) - expected).max() <= 1e-12 * np.abs(expected).max()
