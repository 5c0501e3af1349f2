"""The compiled corotational element pass against its numpy twin, and the polar rotation
against scipy's SVD-based definition, on random, strongly deformed and inverted meshes."""

from __future__ import annotations

import numpy as np
import pytest

from softmj.core.body import Body
from softmj.core.corotation import polar_rotations
from softmj.core.corotation_compiled import polar_rotation, rotation_near
from softmj.core.integrators.corotational import (
    TurnedMatrix,
    corotated_rate,
    corotated_rate_numpy,
    element_pass,
    element_pass_numpy,
)
from softmj.core.meshgen import box, rectangle
from softmj.core.rheology import Material, MaxwellBranch, Spring, lame


def _body(dim: int) -> Body:
    mesh = box((0.03, 0.02, 0.02), (4, 3, 3)) if dim == 3 else rectangle(0.03, 0.02, 5, 4)
    material = Material(
        (Spring(k=lame(2e4, 0.3)), MaxwellBranch(k=lame(5e4, 0.45), c=lame(5e3, 0.45, "c")))
    )
    return Body(mesh=mesh, material=material, density=1000.0, kinematics="corotational")


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("amplitude", [1e-4, 3e-3, 2e-2])
@pytest.mark.parametrize("with_end", [False, True])
def test_element_pass_matches_numpy(dim: int, amplitude: float, with_end: bool) -> None:
    """Rotations, strains and forces to round-off; the largest amplitude inverts some
    elements (checked), so the SVD branch is covered too."""
    body = _body(dim)
    rng = np.random.default_rng(dim)
    turn = _plane_turn(dim, 0.7)
    points = body.mesh.points
    u = ((points @ turn.T - points) + amplitude * rng.standard_normal(points.shape)).ravel()
    u_start = u - 1e-3 * rng.standard_normal(body.n_dofs)
    cells, n_strain = body.mesh.n_cells, body.n_strain
    rate_pairs = rng.uniform(1.0, 2.0, (cells, 2))
    mode_stress = rng.standard_normal((cells, n_strain))
    u_end = u + 1e-3 * rng.standard_normal(body.n_dofs) if with_end else None
    args = (body, u_start, u, u_end, 1e-3, rate_pairs, mode_stress)
    # the start's rotations looked for from a guess near them (in a run: the last pass's)
    guess = polar_rotations(body.corotation.deformation_gradients(u_start) + 0.05 * turn)
    R, R_end, force, strain, end, start = element_pass(*args, guess=guess)
    R0, R_end0, force0, strain0, end0, start0 = element_pass_numpy(*args)
    np.testing.assert_allclose(R_end, R_end0, atol=1e-12)
    np.testing.assert_allclose(end, end0, atol=1e-12)
    if amplitude == 2e-2:  # some elements inverted: the SVD branch
        assert (np.linalg.det(body.corotation.deformation_gradients(u)) <= 0).any()
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(strain, strain0, atol=1e-12)
    np.testing.assert_allclose(start, start0, atol=1e-12)
    np.testing.assert_allclose(force, force0, rtol=0, atol=1e-10 * np.abs(force0).max())


def _plane_turn(dim: int, angle: float) -> np.ndarray:
    """The rotation by angle [rad] in the x-y plane (about z in 3D)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]]) if dim == 2 else np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("inertia", [False, True])
def test_turned_products_match_numpy(dim: int, inertia: bool) -> None:
    """The step matrix applied element by element (compiled) against the assembled numpy
    element matrices (`element_operator`) times the same vector, and the compiled co-rotated
    strain rates against their numpy twin, at rotations of a turned, strained mesh."""
    body = _body(dim)
    rng = np.random.default_rng(10 + dim)
    points = body.mesh.points
    u = (points @ _plane_turn(dim, 0.7).T - points) + 3e-3 * rng.standard_normal(points.shape)
    R, _ = body.corotation.rotations(u.ravel())
    pairs = rng.uniform(1.0, 2.0, (body.mesh.n_cells, 2))
    S = TurnedMatrix(body, R, pairs, body.mass_matrix() if inertia else None)
    x = rng.standard_normal(body.n_dofs)
    expected = S.tocsr() @ x
    np.testing.assert_allclose(S @ x, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    rate, rate0 = corotated_rate(body, R, x), corotated_rate_numpy(body, R, x)
    np.testing.assert_allclose(rate, rate0, rtol=0, atol=1e-12 * np.abs(rate0).max())


def test_polar_rotation_is_the_svd_polar_factor() -> None:
    """Newton's polar factor (det F > 0) and the SVD branch (flat and inverted F) against
    U V^T with the reflection in the smallest singular value, computed here with numpy."""
    rng = np.random.default_rng(3)
    R = np.empty((3, 3))
    for scale in (0.05, 0.5, 1.5):
        for _ in range(50):
            F = np.eye(3) + scale * rng.standard_normal((3, 3))
            U, _, Vt = np.linalg.svd(F)
            if np.linalg.det(U @ Vt) < 0:
                U[:, -1] *= -1
            polar_rotation(F, R)
            np.testing.assert_allclose(R, U @ Vt, atol=1e-10)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)


def _turn(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation by angle [rad] about the unit axis (Rodrigues' formula)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("offset", [1e-6, 5e-3, 0.3, np.pi / 2, np.pi])
def test_rotation_near_is_the_svd_polar_factor(offset: float) -> None:
    """The rotation found from a guess `offset` rad off the answer (near: Newton on the
    rotation; far, 180 degrees where g = 0 at a saddle, or inverted: the cold path) against
    U V^T with the reflection in the smallest singular value, computed here with numpy."""
    rng = np.random.default_rng(5)
    R = np.empty((3, 3))
    for scale in (1e-3, 0.05, 0.5, 1.5):
        for _ in range(40):
            F = np.eye(3) + scale * rng.standard_normal((3, 3))
            U, _, Vt = np.linalg.svd(F)
            if np.linalg.det(U @ Vt) < 0:
                U[:, -1] *= -1
            axis = rng.standard_normal(3)
            guess = U @ Vt @ _turn(axis / np.linalg.norm(axis), offset)
            rotation_near(F, guess, R)
            np.testing.assert_allclose(R, U @ Vt, atol=1e-12)
            np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


def test_rotation_near_keeps_a_carried_rotation_orthogonal() -> None:
    """A rotation carried as the guess over 20 000 small turns stays orthogonal to round-off
    (the guess's rounding does not add up) and is each turn's own rotation."""
    R = np.eye(3)
    out = np.empty((3, 3))
    step = _turn(np.array([0.36, 0.48, 0.8]), 5e-3)
    Q = np.eye(3)
    stretch = np.diag([1.001, 0.999, 1.0])
    for _ in range(20_000):
        Q = step @ Q
        rotation_near(Q @ stretch, R, out)
        R = out.copy()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R, Q, atol=1e-10)  # Q itself carries 20 000 products' rounding


@pytest.mark.parametrize("dim", [2, 3])
def test_inverted_count_matches_numpy(dim: int) -> None:
    """The compiled count of det F <= 0 against numpy's determinants (outputs.inverted_elements),
    at a displacement that inverts some elements and at rest (none)."""
    from softmj.core.outputs import inverted_elements
    from softmj.core.simulation import Simulation

    body = _body(dim)
    sim = Simulation(body, dt=1e-3)
    assert sim.inverted_count() == 0
    u = 2e-2 * np.random.default_rng(7).standard_normal(body.n_dofs)
    sim.state = sim.state.evolve(u=u)
    expected = int(inverted_elements(body, u).sum())
    assert expected > 0
    assert sim.inverted_count() == expected
