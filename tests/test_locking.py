"""The averaged and nodal options (`softmj.core.volumetric`) against locking, closed forms and
the standard element.

* Cook's membrane at nu = 0.4999 in plane strain: the standard triangles lock, the averaged ones
  reach the locking-free tip deflection, the nodal ones within 3 % at 32 x 32.
* A thick-walled tube under internal pressure at nu = 0.499 (3D tetrahedra, plane strain by
  u_z = 0): Lamé's closed form.
* Patch tests: under any uniform strain both options give the standard element's forces, the
  nodal strain is the uniform strain, and a linear field is reproduced exactly, also across two
  regions.
* The nodal mu channel lies between alpha times the element's and the element's own (no
  zero-energy or soft spurious modes below that floor), and a free vibration never gains energy.
* A Maxwell body at nu = 0.3 relaxes after the closed form with every operator, and their
  stiffnesses differ only by discretization error.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from softmj.bench import volumetric as bench_volumetric
from softmj.core import fem
from softmj.core.body import Body
from softmj.core.constraints import PiecewiseLinear
from softmj.core.linsolve import Factorization
from softmj.core.mesh import Mesh
from softmj.core.meshgen import box, rectangle
from softmj.core.rheology import Elastic, Maxwell, ThreeElement
from softmj.core.simulation import Simulation
from softmj.core.volumetric import (
    NODAL_STABILIZATION,
    VOLUMETRIC,
    averaged_lambda_operator,
    nodal_mu_operator,
    nodal_strain_integrals,
    nodal_volume_changes,
)
from softmj.errors import MaterialError, SceneError
from softmj.scene import assemble, build, load_scene

#: Cook's membrane tip deflection u_y(48, 60) for E = 250, nu = 0.4999, F = 100, plane strain.
#: NOT a published value: no mixed-element table for this load case could be retrieved while
#: writing this test, so the reference is the mesh-converged limit of this problem, measured by
#: Richardson extrapolation from 64, 128 and 256 squares per side of four discretizations that
#: do not lock, and which agree to 0.05 %: averaged on the "lecture", "crossed" and "other"
#: diagonals (7.7703, 7.7700, 7.7662) and the standard element on the crossed mesh, whose
#: criss-cross patches are known not to lock (7.7680). Replace by a cited table when one is at
#: hand; the tolerances below are 30-60 times the spread.
COOK_REFERENCE = 7.77
COOK_E, COOK_NU, COOK_FORCE = 250.0, 0.4999, 100.0


def solve_static(body: Body, fixed_dofs: np.ndarray, force: np.ndarray, u_fixed=None):
    """u with K u = f on the free DOFs and u = u_fixed (default 0) on `fixed_dofs`."""
    K = body.matrix(body.spring_data)
    u = np.zeros(body.n_dofs)
    if u_fixed is not None:
        u[fixed_dofs] = u_fixed
    free = np.setdiff1d(np.arange(body.n_dofs), fixed_dofs)
    rhs = force[free] - K[free][:, fixed_dofs] @ u[fixed_dofs]
    u[free] = Factorization(K[free][:, free], "test").solve(rhs)
    return u


def cook_membrane(
    n: int, diagonal: str, total: float = COOK_FORCE
) -> tuple[Mesh, np.ndarray, np.ndarray, np.ndarray]:
    """Cook's membrane (48/44/16) on n x n squares: the mesh, its clamped left nodes, its
    right-edge nodes from bottom to top and the nodal force (n_dofs,) of a total shear
    `total` [N] spread evenly over the right edge."""
    unit = rectangle(1.0, 1.0, n + 1, n + 1, diagonal=diagonal)
    xi, eta = unit.points.T
    points = np.stack([48.0 * xi, 44.0 * xi + eta * (44.0 - 28.0 * xi)], axis=1)
    mesh = Mesh(points=points, cells=unit.cells)
    right = np.flatnonzero(np.isclose(xi, 1.0))
    right = right[np.argsort(eta[right])]
    force = np.zeros(mesh.n_dofs)
    for a, b in zip(right[:-1], right[1:], strict=True):  # equal segments: F / n each
        force[2 * a + 1] += 0.5 * total / n
        force[2 * b + 1] += 0.5 * total / n
    return mesh, np.flatnonzero(np.isclose(xi, 0.0)), right, force


def cook_tip(n: int, volumetric: str, diagonal: str) -> float:
    """Tip deflection of Cook's membrane (clamped left, shear F on the right edge)."""
    mesh, left, right, force = cook_membrane(n, diagonal)
    body = Body(mesh=mesh, material=Elastic(COOK_E, COOK_NU), density=1.0, volumetric=volumetric)
    u = solve_static(body, np.concatenate([2 * left, 2 * left + 1]), force)
    return float(u[2 * right[-1] + 1])


@pytest.mark.parametrize(
    ("n", "diagonal", "averaged_rtol"),
    [(32, "other", 0.06), (64, "other", 0.03), (32, "lecture", 0.03)],
)
def test_cook_membrane_locks_with_standard_and_not_with_averaged(n, diagonal, averaged_rtol):
    standard = cook_tip(n, "standard", diagonal)
    averaged = cook_tip(n, "averaged", diagonal)
    if diagonal == "other":  # the mesh: standard triangles reach 29 % (32), 35 % (64)
        assert standard < 0.4 * COOK_REFERENCE, standard
    else:  # the lecture's diagonal locks less: 64 % at 32 x 32
        assert standard < 0.7 * COOK_REFERENCE, standard
    # measured: 5.6 % low at 32 x 32 and 2.3 % at 64 x 64 on "other", 2.0 % on "lecture"
    assert averaged == pytest.approx(COOK_REFERENCE, rel=averaged_rtol)


def test_cook_membrane_averaged_converges_from_below():
    tips = [cook_tip(n, "averaged", "other") for n in (8, 16, 32)]
    assert tips[0] < tips[1] < tips[2] < COOK_REFERENCE


def test_cook_membrane_nodal_is_within_3_percent_at_32_and_converges_from_below():
    """The issue's acceptance on its mesh ("other" diagonal), where "averaged" is 5.6 % low."""
    tips = [cook_tip(n, "nodal", "other") for n in (8, 16, 32)]
    assert tips[0] < tips[1] < tips[2] < COOK_REFERENCE, tips
    # measured: 12.7 %, 4.6 %, 1.8 % low at 8, 16, 32 (0.8 % at 64)
    assert tips[2] == pytest.approx(COOK_REFERENCE, rel=0.03)
    assert tips[2] > cook_tip(32, "averaged", "other")


# --- 3D: a thick-walled tube under internal pressure ----------------------------------------

TUBE_A, TUBE_B, TUBE_P, TUBE_E, TUBE_NU = 1.0, 2.0, 1.0e3, 1.0e6, 0.499


def quarter_tube(counts: tuple[int, int, int]) -> Mesh:
    """A quarter of the tube a <= r <= b, 0 <= theta <= pi/2, 0 <= z <= 0.25, in tetrahedra."""
    grid = box((TUBE_B - TUBE_A, 0.5 * np.pi, 0.25), counts, origin=(TUBE_A, 0.0, 0.0))
    r, theta, z = grid.points.T
    return Mesh(points=np.stack([r * np.cos(theta), r * np.sin(theta), z], 1), cells=grid.cells)


def tube_loads(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quarter tube's bore nodes (bool, n_nodes), nodal forces of the pressure TUBE_P on
    the bore (n_dofs,) and supported DOFs: u_z = 0 everywhere (plane strain) and the
    symmetry planes."""
    x, y, _ = mesh.points.T
    radius = np.hypot(x, y)
    bore = np.isclose(radius, TUBE_A)
    force = np.zeros((mesh.n_nodes, 3))
    for face in ((0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)):
        tri = mesh.cells[:, face]
        on_bore = bore[tri].all(axis=1)
        corners = mesh.points[tri[on_bore]]
        area_normal = 0.5 * np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        centroid = corners.mean(axis=1)
        outward = np.sign(np.einsum("fi,fi->f", area_normal[:, :2], centroid[:, :2]))
        load = TUBE_P * area_normal * outward[:, None] / 3.0  # pushes the wall away from the axis
        for k in range(3):
            np.add.at(force, tri[on_bore, k], load)
    fixed = [3 * np.arange(mesh.n_nodes) + 2]  # plane strain
    fixed.append(3 * np.flatnonzero(np.isclose(x, 0.0)))  # symmetry planes
    fixed.append(3 * np.flatnonzero(np.isclose(y, 0.0)) + 1)
    return bore, force.ravel(), np.unique(np.concatenate(fixed))


def bore_displacement(mesh: Mesh, bore: np.ndarray, u: np.ndarray) -> float:
    """Mean radial displacement [m] of the bore nodes at displacement u (n_dofs,)."""
    u = u.reshape(-1, 3)
    return float(np.mean(np.einsum("ni,ni->n", u[bore, :2], mesh.points[bore, :2]) / TUBE_A))


def tube_inner_displacement(counts: tuple[int, int, int], volumetric: str) -> float:
    """Mean radial displacement of the bore [m] under pressure TUBE_P, u_z = 0 everywhere."""
    mesh = quarter_tube(counts)
    body = Body(mesh=mesh, material=Elastic(TUBE_E, TUBE_NU), density=1.0, volumetric=volumetric)
    bore, force, fixed = tube_loads(mesh)
    return bore_displacement(mesh, bore, solve_static(body, fixed, force))


def lame_tube_bore() -> float:
    """Lamé's u_r(a) for a plane-strain tube a..b with internal pressure p."""
    a, b, p, E, nu = TUBE_A, TUBE_B, TUBE_P, TUBE_E, TUBE_NU
    return p * a**2 * (1 + nu) / (E * (b**2 - a**2)) * ((1 - 2 * nu) * a + b**2 / a)


def test_thick_tube_at_nu_0499_matches_lame_with_averaged_tetrahedra():
    exact = lame_tube_bore()
    counts = (9, 25, 2)  # 8 x 24 hexahedra of 6 tetrahedra, one layer
    standard = tube_inner_displacement(counts, "standard")
    averaged = tube_inner_displacement(counts, "averaged")
    nodal = tube_inner_displacement(counts, "nodal")
    assert standard < 0.75 * exact, (standard, exact)  # measured: 73 %
    assert averaged == pytest.approx(exact, rel=0.015)  # measured: 0.8 % low (chords of the bore)
    assert nodal == pytest.approx(exact, rel=0.015)  # measured: 0.4 % high


# --- patch tests -----------------------------------------------------------------------------


def jiggled(mesh: Mesh, amount: float, seed: int) -> Mesh:
    """The mesh with its interior nodes moved randomly by up to `amount` of the spacing."""
    points = mesh.points.copy()
    lower, upper = points.min(axis=0), points.max(axis=0)
    interior = np.all((points > lower + 1e-9) & (points < upper - 1e-9), axis=1)
    spacing = np.ptp(points, axis=0).min() / np.sqrt(mesh.n_nodes) ** (2 / mesh.dim)
    shift = np.random.default_rng(seed).uniform(-amount, amount, points.shape) * spacing
    points[interior] += shift[interior]
    return Mesh(points=points, cells=mesh.cells, regions=mesh.regions)


PATCH_MESHES = {
    "triangles": lambda: jiggled(rectangle(0.3, 0.2, 7, 6, diagonal="alternating"), 0.3, 1),
    "tetrahedra": lambda: jiggled(box((0.3, 0.2, 0.1), (5, 4, 3)), 0.2, 2),
}


def two_regions(mesh: Mesh) -> Mesh:
    centroids = mesh.points[mesh.cells].mean(axis=1)
    return mesh.with_regions((centroids[:, 0] > 0.13).astype(int))


def linear_field(mesh: Mesh, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """u = A x + c with a random A (trace nonzero), and A."""
    rng = np.random.default_rng(seed)
    A = rng.uniform(-1e-3, 1e-3, (mesh.dim, mesh.dim)) + 2e-3 * np.eye(mesh.dim)
    return (mesh.points @ A.T + rng.uniform(-1e-3, 1e-3, mesh.dim)).ravel(), A


@pytest.mark.parametrize("name", PATCH_MESHES)
def test_nodal_volumetric_strain_of_a_uniform_strain_is_its_trace(name):
    mesh = PATCH_MESHES[name]()
    body = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0, volumetric="averaged")
    u, A = linear_field(mesh, 3)
    G, node_volumes = nodal_volume_changes(mesh, body.B, body.volumes, np.ones(mesh.n_cells, bool))
    np.testing.assert_allclose(G @ u / node_volumes, np.trace(A), rtol=1e-12)
    assert node_volumes.sum() == pytest.approx(body.volumes.sum(), rel=1e-12)


@pytest.mark.parametrize("name", PATCH_MESHES)
def test_nodal_strain_of_a_uniform_strain_is_that_strain(name):
    mesh = PATCH_MESHES[name]()
    body = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0, volumetric="nodal")
    u, A = linear_field(mesh, 6)
    S, node_volumes = nodal_strain_integrals(
        mesh, body.B, body.volumes, np.ones(mesh.n_cells, bool)
    )
    strain = (S @ u).reshape(mesh.n_nodes, -1) / node_volumes[:, None]
    E = 0.5 * (A + A.T)  # Voigt, engineering shear: (xx, yy, xy) or (xx, yy, zz, yz, zx, xy)
    pairs = [(0, 1)] if mesh.dim == 2 else [(1, 2), (2, 0), (0, 1)]
    voigt = np.concatenate([np.diag(E), [2.0 * E[i, j] for i, j in pairs]])
    np.testing.assert_allclose(strain, np.broadcast_to(voigt, strain.shape), atol=1e-12 * 3e-3)


@pytest.mark.parametrize("volumetric", ["averaged", "nodal"])
@pytest.mark.parametrize("regions", ["one", "two"])
@pytest.mark.parametrize("name", PATCH_MESHES)
def test_forces_equal_standard_forces_under_uniform_strain(name, regions, volumetric):
    mesh = PATCH_MESHES[name]()
    if regions == "two":
        mesh = two_regions(mesh)
    u, _ = linear_field(mesh, 4)
    material = Elastic(1e6, 0.45)
    standard = Body(mesh=mesh, material=material, density=1.0)
    other = Body(mesh=mesh, material=material, density=1.0, volumetric=volumetric)
    for region in standard.J_lam:
        for channel in ("J_lam", "J_mu"):
            f_std = standard.matrix(getattr(standard, channel)[region]) @ u
            f_other = other.matrix(getattr(other, channel)[region]) @ u
            np.testing.assert_allclose(f_other, f_std, atol=1e-12 * np.abs(f_std).max())


@pytest.mark.parametrize("volumetric", ["averaged", "nodal"])
@pytest.mark.parametrize("regions", ["one", "two"])
@pytest.mark.parametrize("name", PATCH_MESHES)
def test_body_reproduces_a_linear_field_from_its_boundary(name, regions, volumetric):
    """Boundary nodes on u = A x + c, interior free: the solve returns the linear field."""
    mesh = PATCH_MESHES[name]()
    if regions == "two":
        mesh = two_regions(mesh)
    # Two regions of one elastic law (a uniform strain is in equilibrium only then), each
    # averaging its own volume change at the nodes they share.
    material = {r: Elastic(1e6, 0.499) for r in np.unique(mesh.regions).tolist()}
    body = Body(mesh=mesh, material=material, density=1.0, volumetric=volumetric)
    u_exact, _ = linear_field(mesh, 5)
    lower, upper = mesh.points.min(axis=0), mesh.points.max(axis=0)
    boundary = np.flatnonzero(
        np.any(np.isclose(mesh.points, lower) | np.isclose(mesh.points, upper), axis=1)
    )
    fixed = (boundary[:, None] * mesh.dim + np.arange(mesh.dim)).ravel()
    u = solve_static(body, fixed, np.zeros(body.n_dofs), u_exact[fixed])
    np.testing.assert_allclose(u, u_exact, atol=1e-9 * np.abs(u_exact).max())


# --- operator structure ----------------------------------------------------------------------


def test_averaged_operator_is_symmetric_semidefinite_with_rank_at_most_the_nodes():
    mesh = PATCH_MESHES["triangles"]()
    body = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0)
    J = averaged_lambda_operator(mesh, body.B, body.volumes, np.ones(mesh.n_cells, bool))
    dense = J.toarray()
    np.testing.assert_allclose(dense, dense.T, atol=1e-14 * np.abs(dense).max())
    eigenvalues = np.linalg.eigvalsh(dense)
    assert eigenvalues.min() > -1e-12 * eigenvalues.max()
    assert np.sum(eigenvalues > 1e-10 * eigenvalues.max()) <= mesh.n_nodes
    standard_rank = np.linalg.matrix_rank(body.matrix(body.J_lam[0]).toarray(), tol=1e-10)
    assert standard_rank > mesh.n_nodes  # one constraint per element: more than the nodes


SUPPORTED_MESHES = {
    "triangles": lambda: rectangle(1.0, 1.0, 7, 7, diagonal="other"),
    "tetrahedra": lambda: box((1.0, 1.0, 1.0), (4, 4, 4)),
}


def supported_free_dofs(mesh: Mesh) -> np.ndarray:
    """The DOFs left free when the nodes on y = 0 are clamped."""
    base = np.flatnonzero(np.isclose(mesh.points[:, 1], 0.0))
    return np.setdiff1d(np.arange(mesh.n_dofs), (base[:, None] * mesh.dim + np.arange(mesh.dim)))


@pytest.mark.parametrize("name", SUPPORTED_MESHES)
def test_nodal_mu_channel_lies_between_alpha_times_the_element_one_and_the_element_one(name):
    """alpha J_mu_elem <= J_mu <= J_mu_elem (Jensen's inequality, `softmj.core.volumetric`): the
    generalized eigenvalues of (J_mu, J_mu_elem) on a clamped body lie in [alpha, 1], with 1
    reached (uniform strains), while the unstabilized nodal operator dips well below alpha
    (its soft spurious modes, which the element share lifts)."""
    mesh = SUPPORTED_MESHES[name]()
    free = supported_free_dofs(mesh)
    standard = Body(mesh=mesh, material=Elastic(1.0, 0.3), density=1.0)
    nodal = Body(mesh=mesh, material=Elastic(1.0, 0.3), density=1.0, volumetric="nodal")
    element = standard.matrix(standard.J_mu[0]).toarray()[np.ix_(free, free)]
    blended = nodal.matrix(nodal.J_mu[0]).toarray()[np.ix_(free, free)]
    np.testing.assert_allclose(blended, blended.T, atol=1e-14 * np.abs(blended).max())
    ratios = scipy.linalg.eigh(blended, element, eigvals_only=True)
    assert ratios[0] >= NODAL_STABILIZATION * (1.0 - 1e-9), ratios[:3]
    assert ratios[-1] == pytest.approx(1.0, abs=1e-9)
    pure = nodal_mu_operator(mesh, nodal.B, nodal.volumes, np.ones(mesh.n_cells, bool))
    pure_ratios = scipy.linalg.eigh(pure.toarray()[np.ix_(free, free)], element, eigvals_only=True)
    assert pure_ratios[0] < 0.5 * NODAL_STABILIZATION  # measured: 0.020 (triangles), 0.032
    assert ratios[0] == pytest.approx(
        NODAL_STABILIZATION + (1.0 - NODAL_STABILIZATION) * pure_ratios[0], rel=0.1
    )


@pytest.mark.parametrize("name", SUPPORTED_MESHES)
def test_nodal_body_has_no_zero_energy_mode_when_supported(name):
    """Nearly incompressible: K >= alpha mu J_mu_elem, so its smallest eigenvalue on a clamped
    body is at least alpha mu times the element J_mu's smallest, which is positive."""
    mesh = SUPPORTED_MESHES[name]()
    free = supported_free_dofs(mesh)
    material = Elastic(1.0, 0.4999)
    standard = Body(mesh=mesh, material=material, density=1.0)
    nodal = Body(mesh=mesh, material=material, density=1.0, volumetric="nodal")
    K = nodal.matrix(nodal.spring_data).toarray()[np.ix_(free, free)]
    element = standard.matrix(standard.J_mu[0]).toarray()[np.ix_(free, free)]
    mu = 1.0 / (2.0 * (1.0 + 0.4999))
    smallest = np.linalg.eigvalsh(K)[0]
    bound = NODAL_STABILIZATION * mu * np.linalg.eigvalsh(element)[0]
    assert smallest >= bound > 0.0, (smallest, bound)


def test_averaged_body_uses_the_two_ring_pattern_and_standard_the_element_pattern():
    mesh = rectangle(0.3, 0.2, 6, 5)
    standard = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0)
    averaged = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0, volumetric="averaged")
    one_ring = fem.SparsePattern.of(mesh)
    assert np.array_equal(standard.pattern.indices, one_ring.indices)
    assert averaged.pattern.nnz > standard.pattern.nnz
    # The mu channel and the mass are the same matrices on the wider pattern.
    for data_avg, data_std in (
        (averaged.J_mu[0], standard.J_mu[0]),
        (averaged.mass_data, standard.mass_data),
    ):
        difference = averaged.matrix(data_avg) - standard.matrix(data_std)
        assert abs(difference).max() <= 1e-12 * abs(standard.matrix(data_std)).max()
    # The averaged J_lam reaches nodes two rings apart, which the element pattern cannot hold.
    J = averaged.matrix(averaged.J_lam[0])
    with pytest.raises(ValueError, match="outside the sparsity pattern"):
        one_ring.scatter(J, "averaged J_lam")


def test_nodal_body_differs_from_the_averaged_one_in_its_mu_channel_only():
    """Same pattern, J_lam and mass as "averaged"; J_mu the blend of the element operator and
    the nodal one built independently here from the averaged strain of each node."""
    mesh = jiggled(rectangle(0.3, 0.2, 6, 5, diagonal="alternating"), 0.3, 8)
    averaged = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0, volumetric="averaged")
    nodal = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=1.0, volumetric="nodal")
    assert np.array_equal(nodal.pattern.indices, averaged.pattern.indices)
    np.testing.assert_array_equal(nodal.J_lam[0], averaged.J_lam[0])
    np.testing.assert_array_equal(nodal.mass_data, averaged.mass_data)
    # sum_n V_n eps_n^T I_mu eps_n, eps_n the V_e / 3 weighted mean of the element strains at
    # node n, as a dense loop over nodes (not through nodal_strain_integrals)
    _, I_mu = fem.lame_operators(2)
    dofs = fem.cell_dofs(mesh)
    expected = np.zeros((mesh.n_dofs, mesh.n_dofs))
    for node in range(mesh.n_nodes):
        at = np.flatnonzero((mesh.cells == node).any(axis=1))
        weights = nodal.volumes[at] / 3.0
        strain = np.zeros((3, mesh.n_dofs))  # eps_n as a linear map of u
        for cell, weight in zip(at, weights, strict=True):
            strain[:, dofs[cell]] += weight * nodal.B[cell]
        strain /= weights.sum()
        expected += weights.sum() * strain.T @ I_mu @ strain
    element = averaged.matrix(averaged.J_mu[0]).toarray()
    expected = NODAL_STABILIZATION * element + (1.0 - NODAL_STABILIZATION) * expected
    actual = nodal.matrix(nodal.J_mu[0]).toarray()
    np.testing.assert_allclose(actual, expected, atol=1e-12 * np.abs(expected).max())
    assert np.abs(actual - element).max() > 0.01 * np.abs(element).max()


# --- Maxwell relaxation at nu = 0.3 ------------------------------------------------------------

MAXWELL_E, MAXWELL_C, MAXWELL_NU = 1.0e5, 2.0e4, 0.3  # tau = 0.2 s
RAMP, HOLD, DT, PULL = 0.1, 0.6, 0.01, 1e-3


def plate(volumetric: str, material) -> tuple[Body, np.ndarray, np.ndarray]:
    mesh = rectangle(0.1, 0.1, 9, 9)
    body = Body(mesh=mesh, material=material, density=1000.0, volumetric=volumetric)
    y = mesh.points[:, 1]
    return body, np.flatnonzero(np.isclose(y, 0.0)), np.flatnonzero(np.isclose(y, 0.1))


def static_pull_force(volumetric: str) -> float:
    """Force [N] to pull the clamped plate's top edge up by PULL, elastic with E."""
    body, bottom, top = plate(volumetric, Elastic(MAXWELL_E, MAXWELL_NU))
    fixed = np.concatenate([2 * bottom, 2 * bottom + 1, 2 * top, 2 * top + 1])
    u_fixed = np.concatenate([0 * bottom, 0 * bottom, 0 * top, PULL + 0 * top]).astype(float)
    u = solve_static(body, fixed, np.zeros(body.n_dofs), u_fixed)
    return float((body.matrix(body.spring_data) @ u)[2 * top + 1].sum())


def relaxation_force(volumetric: str) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and the top edge's pulling force [N] of the Maxwell plate, ramp then hold."""
    body, bottom, top = plate(volumetric, Maxwell(MAXWELL_E, MAXWELL_C, MAXWELL_NU))
    sim = Simulation(body, dt=DT, inertia=False)
    sim.fix("base", bottom)
    path = PiecewiseLinear(np.array([0.0, RAMP]), np.array([[0.0, 0.0], [0.0, PULL]]))
    sim.prescribe("pull", top, path)
    records = sim.run(RAMP + HOLD, record=("multipliers",))
    pulls = [m.get("pull", np.zeros(2 * top.size)) for m in records.fields["multipliers"]]
    force = [np.asarray(f).reshape(-1, 2)[:, 1].sum() for f in pulls]
    return np.array(records.t), np.array(force)


def maxwell_unit(t: np.ndarray) -> np.ndarray:
    """Closed-form force per unit elastic force of a Maxwell solid under the ramp-hold pull."""
    tau = MAXWELL_C / MAXWELL_E
    ramp = tau / RAMP * -np.expm1(-np.minimum(t, RAMP) / tau)
    return ramp * np.exp(-np.maximum(t - RAMP, 0.0) / tau)


def test_maxwell_plate_relaxes_after_the_closed_form_with_every_operator():
    k = {v: static_pull_force(v) for v in ("standard", "averaged", "nodal")}
    for volumetric, elastic_force in k.items():
        t, force = relaxation_force(volumetric)
        expected = elastic_force * maxwell_unit(t)
        np.testing.assert_allclose(force, expected, atol=1e-9 * np.abs(expected).max())
    # Same Maxwell physics, a different discretization: a small, nonzero difference
    # (measured: the averaged plate is 0.27 % softer on this 8 x 8 mesh, the nodal one 1.4 %).
    assert 1e-4 < abs(k["averaged"] / k["standard"] - 1.0) < 0.05
    assert 1e-4 < abs(k["nodal"] / k["standard"] - 1.0) < 0.05


# --- options -----------------------------------------------------------------------------------


def test_nodal_with_corotational_kinematics_is_a_named_error():
    pattern = r"body 'dough': volumetric = 'nodal' is not supported with corotational"
    with pytest.raises(MaterialError, match=pattern):
        Body(
            mesh=rectangle(0.1, 0.1, 3, 3),
            material=Elastic(1e5, 0.45),
            density=1000.0,
            kinematics="corotational",
            volumetric="nodal",
            name="dough",
        )


def test_unknown_volumetric_option_is_a_named_error():
    with pytest.raises(MaterialError, match=r"body 'dough'.*volumetric.*'mean'"):
        Body(
            mesh=rectangle(0.1, 0.1, 3, 3),
            material=Elastic(1e5, 0.45),
            density=1000.0,
            volumetric="mean",
            name="dough",
        )


# --- the scene key ------------------------------------------------------------------------------

SCENE = """\
name = "dough"

[solver]
dt = 0.01
duration = 0.02

[[bodies]]
name = "dough"
density = 1000.0
thickness = 0.01
mesh = { generator = "rectangle", width = 0.1, height = 0.1, nx = 4, ny = 4 }
material = { preset = "Maxwell", E = 1e5, c = 1e4, nu = 0.499 }
"""


def scene_body(tmp_path, extra: str) -> Body:
    path = tmp_path / "dough.toml"
    path.write_text(SCENE + extra)
    spec = load_scene(path)
    return build(spec, assemble(spec, record=False)).bodies["dough"].sim.body


def test_scene_volumetric_key_builds_an_averaged_body(tmp_path):
    assert scene_body(tmp_path, "").volumetric == "standard"
    for option in ("averaged", "nodal"):
        body = scene_body(tmp_path, f'volumetric = "{option}"\n')
        assert body.volumetric == option
        assert body.pattern.nnz > fem.SparsePattern.of(body.mesh).nnz


def test_scene_bad_volumetric_names_the_file_and_key(tmp_path):
    with pytest.raises(SceneError) as error:
        scene_body(tmp_path, 'volumetric = "mean"\n')
    message = str(error.value)
    assert message.startswith(f"{tmp_path / 'dough.toml'}: bodies[0].volumetric: "), message
    assert "'mean'" in message


def test_scene_averaged_corotational_builds_and_nodal_corotational_names_the_body(tmp_path):
    body = scene_body(tmp_path, 'volumetric = "averaged"\nkinematics = "corotational"\n')
    assert (body.volumetric, body.kinematics) == ("averaged", "corotational")
    with pytest.raises(SceneError) as error:
        scene_body(tmp_path, 'volumetric = "nodal"\nkinematics = "corotational"\n')
    message = str(error.value)
    assert message.startswith(f"{tmp_path / 'dough.toml'}: bodies[0]: "), message
    assert "body 'dough'" in message and "not supported with corotational" in message


@pytest.mark.parametrize("volumetric", ["averaged", "nodal"])
def test_body_keeps_the_energy_account_closed(volumetric):
    """Dynamic, nearly incompressible, three-element: the account closes as for a standard body."""
    mesh = rectangle(0.1, 0.1, 6, 6)
    body = Body(
        mesh=mesh,
        material=ThreeElement(1e5, 40.0, 2e5, 0.499),
        density=1000.0,
        thickness=0.01,
        volumetric=volumetric,
    )
    sim = Simulation(body, dt=1e-3, gravity=(0.0, -9.81), energy=True)
    sim.fix("base", np.flatnonzero(np.isclose(mesh.points[:, 1], 0.0)))
    top = np.flatnonzero(np.isclose(mesh.points[:, 1], 0.1))
    path = PiecewiseLinear(np.array([0.0, 0.05]), np.array([[0.0, 0.0], [0.0, -0.01]]))
    sim.prescribe("push", top[1:-1], path)
    sim.run(0.1)
    assert sim.account.totals()["stored"] > 0.0
    assert sim.account.balance_error() <= 1e-9


@pytest.mark.parametrize("integrator", ["trapezoid", "implicit"])
def test_nodal_free_vibration_never_gains_energy(integrator):
    """A clamped elastic block at nu = 0.4999 set moving with a random velocity (every mode,
    the softest spurious ones included): its energy is kept to round-off by the trapezoid and
    never grows under backward Euler, and the displacement stays within the energy's bound
    |u|^2 <= 2 E0 / lambda_min(K) (a mode growing without energy, as an indefinite K allows,
    would break it)."""
    mesh = rectangle(0.1, 0.1, 9, 9, diagonal="other")
    body = Body(
        mesh=mesh,
        material=Elastic(1e5, 0.4999),
        density=1000.0,
        thickness=0.01,
        volumetric="nodal",
    )
    sim = Simulation(body, dt=2e-4, integrator=integrator, energy=True)
    base = np.flatnonzero(np.isclose(mesh.points[:, 1], 0.0))
    sim.fix("base", base)
    v = np.random.default_rng(7).uniform(-0.1, 0.1, (mesh.n_nodes, 2))
    v[base] = 0.0
    sim.set_initial(v=v)
    assert sim.account is not None
    energies = [sim.account.initial]
    largest = 0.0
    for _ in range(300):
        state = sim.step()
        energies.append(sim.account.kinetic + sum(sim.account.stored.values()))
        largest = max(largest, float(state.u @ state.u))
    energies = np.array(energies)
    free = supported_free_dofs(mesh)
    K = body.matrix(body.spring_data).toarray()[np.ix_(free, free)]
    assert largest <= 2.0 * energies[0] / np.linalg.eigvalsh(K)[0]
    if integrator == "trapezoid":
        np.testing.assert_allclose(energies, energies[0], rtol=1e-9)
    else:
        assert np.all(np.diff(energies) <= 1e-12 * energies[0])
        assert energies[-1] < 0.99 * energies[0]


def test_volumetric_bench_measures_every_option_on_its_pattern():
    """`softmj bench volumetric`'s figures on a tiny mesh: positive, and the averaged and
    nodal options on the (same) 2-ring pattern, wider than the standard one."""
    mesh = rectangle(0.1, 0.1, 5, 5, diagonal="other")
    figures = {option: bench_volumetric.measure(mesh, option, quick=True) for option in VOLUMETRIC}
    assert figures["standard"]["nnz"] < figures["averaged"]["nnz"] == figures["nodal"]["nnz"]
    for row in figures.values():
        assert row["n_dofs"] == mesh.n_dofs
        assert all(np.isfinite(value) and value > 0 for value in row.values())
