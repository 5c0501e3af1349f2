"""P1 assembly against exact answers: rigid modes, patch tests, textbook element stiffness, mass.

Every expected value here is computed independently of softmj.core.fem: closed-form measures and
masses, rigid motions written out by hand, the textbook B and D matrices of a linear triangle and
tetrahedron built from (E, nu), and tractions of a uniform stress integrated over the boundary
facets with normals and lengths/areas computed in this file.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softmj.core.body import Body
from softmj.core.mesh import Mesh
from softmj.core.meshgen import box, cylinder, disk, rectangle
from softmj.core.outputs import element_strain, element_stress, von_mises
from softmj.core.problem import State
from softmj.core.rheology import Elastic, StandardLinearSolid, lame

E, NU, RHO = 3.0e6, 0.3, 1100.0
THICKNESS = 0.02
DIAGONALS = ["lecture", "other", "alternating", "crossed"]


def inscribed_polygon_area(radius: float, n_sides: int) -> float:
    """Area of the regular n-gon inscribed in a circle of the given radius."""
    return 0.5 * n_sides * radius**2 * math.sin(2.0 * math.pi / n_sides)


# Meshes with a closed-form measure and a point inside (all domains are convex). Origins are off
# zero so that rotations about the origin are not rotations about the centroid.
MESHES = {
    **{
        f"rectangle-{d}": (
            lambda d=d: rectangle(0.3, 0.2, 5, 4, diagonal=d, origin=(-1.0, 2.0)),
            0.3 * 0.2,
            np.array([-0.85, 2.1]),
        )
        for d in DIAGONALS
    },
    "disk": (
        lambda: disk(0.4, 3, center=(1.0, -2.0)),
        inscribed_polygon_area(0.4, 18),
        np.array([1.0, -2.0]),
    ),
    "box": (
        lambda: box((0.3, 0.2, 0.1), (4, 3, 3), origin=(1.0, -1.0, 0.5)),
        0.3 * 0.2 * 0.1,
        np.array([1.15, -0.9, 0.55]),
    ),
    "cylinder": (
        lambda: cylinder(0.2, 0.5, 2, 3, center=(0.1, 0.2, -0.3)),
        inscribed_polygon_area(0.2, 12) * 0.5,
        np.array([0.1, 0.2, -0.05]),
    ),
}


def make_body(mesh: Mesh, **kwargs) -> Body:
    kwargs.setdefault("material", Elastic(E, NU))
    kwargs.setdefault("density", RHO)
    return Body(mesh=mesh, thickness=THICKNESS, **kwargs)


def domain_volume(name: str, mesh: Mesh) -> float:
    """Closed-form volume of the body: area times thickness in 2D."""
    measure = MESHES[name][1]
    return measure * THICKNESS if mesh.dim == 2 else measure


def rigid_modes(points: np.ndarray) -> np.ndarray:
    """Linearized rigid motions written out by hand, shape (n_modes, n_dofs).

    2D: translations x, y and the rotation u = (-y, x). 3D: translations x, y, z and the
    rotations omega x r about the three axes.
    """
    n, dim = points.shape
    x, y = points[:, 0], points[:, 1]
    zero, one = np.zeros(n), np.ones(n)
    if dim == 2:
        fields = [(one, zero), (zero, one), (-y, x)]
    else:
        z = points[:, 2]
        fields = [
            (one, zero, zero),
            (zero, one, zero),
            (zero, zero, one),
            (zero, -z, y),  # about x
            (z, zero, -x),  # about y
            (-y, x, zero),  # about z
        ]
    return np.array([np.stack(f, axis=1).ravel() for f in fields])


def voigt_of_gradient(G: np.ndarray) -> np.ndarray:
    """Symmetric part of a displacement gradient in the core's Voigt order, engineering shear."""
    if G.shape == (2, 2):
        return np.array([G[0, 0], G[1, 1], G[0, 1] + G[1, 0]])
    return np.array(
        [G[0, 0], G[1, 1], G[2, 2], G[1, 2] + G[2, 1], G[2, 0] + G[0, 2], G[0, 1] + G[1, 0]]
    )


def affine_field(points: np.ndarray, G: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Nodal DOFs of u(x) = G x + c, node-interleaved, shape (n_dofs,)."""
    return (points @ G.T + c).ravel()


def uniform_stress_tensor(G: np.ndarray, lam: float, mu: float) -> np.ndarray:
    """sigma = lam tr(eps) I + 2 mu eps for eps = sym(G), shape (dim, dim)."""
    eps = 0.5 * (G + G.T)
    return lam * np.trace(eps) * np.eye(len(G)) + 2.0 * mu * eps


def outward_facet_normals(mesh: Mesh, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals and lengths/areas of mesh.boundary_facets(), computed here.

    The orientation is taken from the geometry, not from the facet ordering: for a convex
    domain, the outward normal points away from any interior point.
    """
    facets = mesh.boundary_facets()
    corners = mesh.points[facets]
    if mesh.dim == 2:
        d = corners[:, 1] - corners[:, 0]
        normal = np.stack([d[:, 1], -d[:, 0]], axis=1)
        measure = np.linalg.norm(d, axis=1)
    else:
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        measure = 0.5 * np.linalg.norm(normal, axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    away = np.einsum("fd,fd->f", normal, corners.mean(axis=1) - inside)
    assert np.all(np.abs(away) > 1e-9)
    return normal * np.sign(away)[:, None], measure


# --- rigid-body modes and zero-energy modes ---------------------------------------------


@pytest.mark.parametrize("name", MESHES)
def test_rigid_motions_are_in_the_null_space_of_J_lam_and_J_mu(name):
    mesh = MESHES[name][0]()
    body = make_body(mesh)
    modes = rigid_modes(mesh.points)
    assert len(modes) == (3 if mesh.dim == 2 else 6)
    stretch = affine_field(mesh.points, np.diag([1.0] + [0.0] * (mesh.dim - 1)), 0.0)
    for J_data in (body.J_lam[0], body.J_mu[0], body.spring_data):
        J = body.matrix(J_data)
        scale = abs(J).sum(axis=1).max() * np.abs(modes).max()
        forces = np.array([J @ r for r in modes])
        assert np.abs(forces).max() <= 1e-12 * scale
        # Not vacuous: a non-rigid motion (a uniform stretch) does load the boundary.
        assert np.abs(J @ stretch).max() > 1e-3 * scale


@pytest.mark.parametrize(
    "make",
    [
        *[lambda d=d: rectangle(0.3, 0.2, 4, 3, diagonal=d, origin=(-1.0, 2.0)) for d in DIAGONALS],
        lambda: disk(0.4, 2, center=(1.0, -2.0)),
        lambda: box((0.3, 0.2, 0.1), (3, 3, 2), origin=(1.0, -1.0, 0.5)),
        lambda: cylinder(0.2, 0.5, 2, 2),
    ],
    ids=[*[f"rectangle-{d}" for d in DIAGONALS], "disk", "box", "cylinder"],
)
def test_stiffness_has_exactly_the_rigid_zero_energy_modes(make):
    """Eigenvalues of the dense K (and of J_mu alone): exactly 3 (2D) or 6 (3D) near zero."""
    mesh = make()
    body = make_body(mesh)
    n_rigid = 3 if mesh.dim == 2 else 6
    for data in (body.spring_data, body.J_mu[0]):
        eigenvalues = np.linalg.eigvalsh(body.matrix(data).toarray())
        assert eigenvalues.min() > -1e-10 * eigenvalues.max()  # positive semidefinite
        near_zero = np.abs(eigenvalues) <= 1e-10 * eigenvalues.max()
        assert near_zero.sum() == n_rigid
        assert eigenvalues[n_rigid] > 1e-6 * eigenvalues.max()  # a clear gap, no soft modes


# --- patch tests ------------------------------------------------------------------------


PATCH_CASES = [(name, "strain") for name in MESHES] + [
    (name, "stress") for name in MESHES if name.startswith(("rectangle", "disk"))
]


@pytest.mark.parametrize("name, plane", PATCH_CASES)
def test_uniform_strain_patch_test(name, plane):
    """u = G x + c: element strains are sym(G) and K u is the boundary traction of sigma.

    The expected nodal force is assembled here from the facets: each facet F with outward unit
    normal n and length/area |F| carries the traction sigma n, whose consistent P1 share at
    each of its dim nodes is |F| / dim (times the thickness in 2D). Interior nodes get nothing.
    """
    mesh = MESHES[name][0]()
    rng = np.random.default_rng(7)
    G = 1e-3 * rng.standard_normal((mesh.dim, mesh.dim))
    c = 1e-3 * rng.standard_normal(mesh.dim)
    body = make_body(mesh, plane=plane)
    u = affine_field(mesh.points, G, c)

    strain = element_strain(body, u)
    expected_strain = np.broadcast_to(voigt_of_gradient(G), strain.shape)
    np.testing.assert_allclose(strain, expected_strain, rtol=0, atol=1e-12 * np.abs(G).max())

    pair = lame(E, NU)
    lam = 2 * pair.lam * pair.mu / (pair.lam + 2 * pair.mu) if plane == "stress" else pair.lam
    sigma = uniform_stress_tensor(G, lam, pair.mu)
    normals, measures = outward_facet_normals(mesh, MESHES[name][2])
    weight = measures / mesh.dim * (THICKNESS if mesh.dim == 2 else 1.0)
    expected = np.zeros((mesh.n_nodes, mesh.dim))
    for k in range(mesh.dim):
        np.add.at(expected, mesh.boundary_facets()[:, k], weight[:, None] * normals @ sigma.T)

    forces = (body.matrix(body.spring_data) @ u).reshape(-1, mesh.dim)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(forces, expected, rtol=0, atol=1e-10 * scale)
    # Balance at interior nodes, picked by geometry (strictly inside the bounding box / disk).
    lower, upper = mesh.points.min(axis=0), mesh.points.max(axis=0)
    if name in ("disk", "cylinder"):
        centre = MESHES[name][2][:2]
        radial = np.linalg.norm(mesh.points[:, :2] - centre, axis=1)
        inside = radial < radial.max() - 1e-9
        if mesh.dim == 3:
            inside &= (mesh.points[:, 2] > lower[2] + 1e-9) & (mesh.points[:, 2] < upper[2] - 1e-9)
    else:
        inside = np.all((mesh.points > lower + 1e-9) & (mesh.points < upper - 1e-9), axis=1)
    assert inside.sum() > 0
    assert np.abs(forces[inside]).max() <= 1e-10 * scale
    # The boundary forces are the traction integrals, hence sum to zero (sigma is divergence-free).
    assert np.abs(forces.sum(axis=0)).max() <= 1e-10 * scale


def test_region_split_does_not_change_the_stiffness():
    """J is a sum over cells: two regions with the same material give the one-region K."""
    mesh = rectangle(0.3, 0.2, 5, 4, diagonal="alternating")
    centroids = mesh.points[mesh.cells].mean(axis=1)
    split = mesh.with_regions((centroids[:, 0] > 0.15).astype(int))
    one, two = make_body(mesh), make_body(split, material={0: Elastic(E, NU), 1: Elastic(E, NU)})
    np.testing.assert_allclose(two.J_lam[0] + two.J_lam[1], one.J_lam[0], rtol=1e-13, atol=1e-20)
    np.testing.assert_allclose(two.spring_data, one.spring_data, rtol=1e-13, atol=1e-9)
    assert np.abs(two.J_lam[0]).max() > 0 and np.abs(two.J_lam[1]).max() > 0


# --- single-element stiffness against the textbook ---------------------------------------


def textbook_triangle_B(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """B = 1/(2A) [[b1 0 b2 0 b3 0], [0 c1 0 c2 0 c3], [c1 b1 c2 b2 c3 b3]] and the area A.

    b_i = y_j - y_k, c_i = x_k - x_j for (i, j, k) cyclic.
    """
    (x1, y1), (x2, y2), (x3, y3) = xy
    area = 0.5 * ((x2 - x1) * (y3 - y1) - (x3 - x1) * (y2 - y1))
    b = [y2 - y3, y3 - y1, y1 - y2]
    c = [x3 - x2, x1 - x3, x2 - x1]
    B = np.array(
        [
            [b[0], 0, b[1], 0, b[2], 0],
            [0, c[0], 0, c[1], 0, c[2]],
            [c[0], b[0], c[1], b[1], c[2], b[2]],
        ]
    )
    return B / (2.0 * area), area


def textbook_tetrahedron_B(xyz: np.ndarray) -> tuple[np.ndarray, float]:
    """B of the linear tetrahedron, textbook Voigt order (xx, yy, zz, xy, yz, zx), and volume.

    N_i = a_i + b_i x + c_i y + d_i z from inverting [[1, x_j, y_j, z_j]]; the shear order
    differs from the core's, which leaves B^T D B unchanged for an isotropic D.
    """
    C = np.hstack([np.ones((4, 1)), xyz])
    coefficients = np.linalg.inv(C)  # column i holds (a_i, b_i, c_i, d_i)
    volume = np.linalg.det(C) / 6.0
    B = np.zeros((6, 12))
    for i in range(4):
        b, c, d = coefficients[1:, i]
        B[:, 3 * i : 3 * i + 3] = [[b, 0, 0], [0, c, 0], [0, 0, d], [c, b, 0], [0, d, c], [d, 0, b]]
    return B, volume


def textbook_D_plane_strain(E: float, nu: float) -> np.ndarray:
    f = E / ((1 + nu) * (1 - 2 * nu))
    return f * np.array([[1 - nu, nu, 0], [nu, 1 - nu, 0], [0, 0, (1 - 2 * nu) / 2]])


def textbook_D_plane_stress(E: float, nu: float) -> np.ndarray:
    return E / (1 - nu**2) * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, (1 - nu) / 2]])


def textbook_D_3d(E: float, nu: float) -> np.ndarray:
    f = E / ((1 + nu) * (1 - 2 * nu))
    a, b, s = 1 - nu, nu, (1 - 2 * nu) / 2
    return f * np.array(
        [
            [a, b, b, 0, 0, 0],
            [b, a, b, 0, 0, 0],
            [b, b, a, 0, 0, 0],
            [0, 0, 0, s, 0, 0],
            [0, 0, 0, 0, s, 0],
            [0, 0, 0, 0, 0, s],
        ]
    )


TRIANGLE = np.array([[0.1, 0.2], [1.3, 0.4], [0.5, 1.1]])
TETRAHEDRON = np.array([[0.1, 0.0, 0.2], [1.2, 0.3, 0.1], [0.4, 1.1, 0.0], [0.3, 0.2, 0.9]])


def test_textbook_B_of_this_file_is_right():
    """The test's own B: a linear field is differentiated exactly (guards the reference)."""
    G2 = np.array([[0.3, -0.7], [1.1, 0.2]])
    B, _ = textbook_triangle_B(TRIANGLE)
    np.testing.assert_allclose(B @ (TRIANGLE @ G2.T).ravel(), [0.3, 0.2, 0.4], rtol=0, atol=1e-14)
    G3 = np.arange(9.0).reshape(3, 3) / 10
    B, volume = textbook_tetrahedron_B(TETRAHEDRON)
    assert volume > 0
    expected = [G3[0, 0], G3[1, 1], G3[2, 2], G3[0, 1] + G3[1, 0], G3[1, 2] + G3[2, 1]]
    expected.append(G3[2, 0] + G3[0, 2])
    np.testing.assert_allclose(B @ (TETRAHEDRON @ G3.T).ravel(), expected, rtol=0, atol=1e-14)


def assert_matrices_equal(actual: np.ndarray, expected: np.ndarray, rtol: float = 1e-12) -> None:
    np.testing.assert_allclose(actual, expected, rtol=0, atol=rtol * np.abs(expected).max())


def test_single_triangle_stiffness_is_textbook_plane_strain():
    mesh = Mesh(points=TRIANGLE, cells=np.array([[0, 1, 2]]))
    body = make_body(mesh)
    pair = lame(E, NU)
    B, area = textbook_triangle_B(TRIANGLE)
    expected = THICKNESS * area * B.T @ textbook_D_plane_strain(E, NU) @ B
    combined = pair.lam * body.J_lam[0] + pair.mu * body.J_mu[0]
    assert_matrices_equal(body.matrix(combined).toarray(), expected)
    assert_matrices_equal(body.matrix(body.spring_data).toarray(), expected)


def test_single_triangle_plane_stress_uses_the_plane_stress_D():
    mesh = Mesh(points=TRIANGLE, cells=np.array([[0, 1, 2]]))
    body = make_body(mesh, plane="stress")
    B, area = textbook_triangle_B(TRIANGLE)
    expected = THICKNESS * area * B.T @ textbook_D_plane_stress(E, NU) @ B
    assert_matrices_equal(body.matrix(body.spring_data).toarray(), expected)
    # And it is not the plane-strain matrix (the two differ by far more than the tolerance).
    strain = THICKNESS * area * B.T @ textbook_D_plane_strain(E, NU) @ B
    assert np.abs(strain - expected).max() > 0.1 * np.abs(expected).max()


def test_single_tetrahedron_stiffness_is_textbook():
    mesh = Mesh(points=TETRAHEDRON, cells=np.array([[0, 1, 2, 3]]))
    body = make_body(mesh)
    pair = lame(E, NU)
    B, volume = textbook_tetrahedron_B(TETRAHEDRON)
    expected = volume * B.T @ textbook_D_3d(E, NU) @ B
    combined = pair.lam * body.J_lam[0] + pair.mu * body.J_mu[0]
    assert_matrices_equal(body.matrix(combined).toarray(), expected)
    assert_matrices_equal(body.matrix(body.spring_data).toarray(), expected)


def test_lame_constants_are_the_textbook_ones():
    """lam = E nu/((1+nu)(1-2nu)), mu = E/(2(1+nu)), checked on D: D_11 = lam + 2 mu."""
    pair = lame(E, NU)
    D = textbook_D_3d(E, NU)
    assert pair.lam + 2 * pair.mu == pytest.approx(D[0, 0], rel=1e-14)
    assert pair.lam == pytest.approx(D[0, 1], rel=1e-14)
    assert pair.mu == pytest.approx(D[3, 3], rel=1e-14)


# --- measures, mass and gravity ------------------------------------------------------------


@pytest.mark.parametrize("name", MESHES)
def test_element_measures_sum_to_the_domain_volume(name):
    mesh = MESHES[name][0]()
    body = make_body(mesh)
    assert body.volumes.min() > 0
    assert body.volumes.sum() == pytest.approx(domain_volume(name, mesh), rel=1e-12)


@pytest.mark.parametrize("name", MESHES)
def test_consistent_and_lumped_mass_total_rho_V_per_component(name):
    mesh = MESHES[name][0]()
    dim = mesh.dim
    total = RHO * domain_volume(name, mesh)
    consistent = make_body(mesh).mass_matrix()
    lumped_body = make_body(mesh, mass="lumped")
    lumped = lumped_body.mass_matrix()
    for k in range(dim):
        e_k = np.zeros((mesh.n_nodes, dim))
        e_k[:, k] = 1.0
        e_k = e_k.ravel()
        for M in (consistent, lumped):
            assert e_k @ (M @ e_k) == pytest.approx(total, rel=1e-12)
            for other in range(dim):  # no coupling between components
                if other != k:
                    e_o = np.roll(e_k.reshape(-1, dim), other - k, axis=1).ravel()
                    assert abs(e_o @ (M @ e_k)) <= 1e-14 * total
    assert lumped_body.node_masses.sum() == pytest.approx(total, rel=1e-12)
    # The lumped matrix is diagonal and equals the row sums of the consistent one.
    off_diagonal = lumped.toarray() - np.diag(lumped.diagonal())
    assert np.abs(off_diagonal).max() == 0.0
    row_sums = np.asarray(consistent.sum(axis=1)).ravel()
    np.testing.assert_allclose(lumped.diagonal(), row_sums, rtol=1e-12)
    np.testing.assert_allclose(
        lumped.diagonal(), np.repeat(lumped_body.node_masses, dim), rtol=1e-12
    )


def test_consistent_mass_integrates_the_second_moment_exactly():
    """u = (x, 0): u^T M u = rho t int x^2 dA = rho t h ((x0 + w)^3 - x0^3)/3 (P1 is exact)."""
    x0, w, h = -1.0, 0.3, 0.2
    mesh = rectangle(w, h, 5, 4, diagonal="alternating", origin=(x0, 2.0))
    M = make_body(mesh).mass_matrix()
    u = np.stack([mesh.points[:, 0], np.zeros(mesh.n_nodes)], axis=1).ravel()
    expected = RHO * THICKNESS * h * ((x0 + w) ** 3 - x0**3) / 3.0
    assert u @ (M @ u) == pytest.approx(expected, rel=1e-12)
    # The lumped mass does not integrate x^2 exactly on this mesh (so the check has teeth).
    lumped = make_body(mesh, mass="lumped").mass_matrix()
    assert u @ (lumped @ u) != pytest.approx(expected, rel=1e-6)


def test_gravity_load_sums_to_m_g_with_two_densities():
    w, h = 0.3, 0.2
    mesh = rectangle(w, h, 7, 4, diagonal="crossed")
    centroids = mesh.points[mesh.cells].mean(axis=1)
    layered = mesh.with_regions((centroids[:, 0] > w / 2).astype(int))  # split on a grid line
    rho = {0: 900.0, 1: 2500.0}
    body = make_body(layered, material=Elastic(E, NU), density=rho)
    mass = (rho[0] + rho[1]) * (w / 2) * h * THICKNESS
    assert body.total_mass() == pytest.approx(mass, rel=1e-12)
    g = np.array([0.3, -9.81])
    load = body.gravity_load(g).reshape(-1, 2)
    np.testing.assert_allclose(load.sum(axis=0), mass * g, rtol=1e-12)
    box_mesh = box((0.3, 0.2, 0.1), (4, 3, 3))
    box_body = make_body(box_mesh)
    g3 = np.array([0.0, 0.0, -9.81])
    np.testing.assert_allclose(
        box_body.gravity_load(g3).reshape(-1, 3).sum(axis=0), RHO * 0.006 * g3, rtol=1e-12
    )


# --- stress outputs --------------------------------------------------------------------------


def von_mises_of_tensor(sigma: np.ndarray) -> float:
    """sqrt(3/2 s:s) with s the deviator of the full 3x3 stress tensor."""
    s = sigma - np.trace(sigma) / 3.0 * np.eye(3)
    return math.sqrt(1.5 * np.sum(s * s))


def voigt_of_stress(sigma: np.ndarray) -> np.ndarray:
    if sigma.shape == (2, 2):
        return np.array([sigma[0, 0], sigma[1, 1], sigma[0, 1]])
    return np.array([sigma[0, 0], sigma[1, 1], sigma[2, 2], sigma[1, 2], sigma[2, 0], sigma[0, 1]])


@pytest.mark.parametrize(
    "make, plane",
    [
        (lambda: rectangle(0.3, 0.2, 5, 4, diagonal="crossed", origin=(-1.0, 2.0)), "strain"),
        (lambda: rectangle(0.3, 0.2, 5, 4, diagonal="crossed", origin=(-1.0, 2.0)), "stress"),
        (lambda: disk(0.4, 2), "strain"),
        (lambda: box((0.3, 0.2, 0.1), (3, 3, 3)), "strain"),
    ],
    ids=["rectangle-plane-strain", "rectangle-plane-stress", "disk", "box"],
)
def test_element_stress_and_von_mises_of_a_uniform_strain(make, plane):
    """sigma = lam tr(eps) I + 2 mu eps; in plane strain sigma_zz = lam (exx + eyy) enters von
    Mises, in plane stress sigma_zz = 0 and lam is the plane-stress 2 lam mu/(lam + 2 mu)."""
    mesh = make()
    dim = mesh.dim
    G = np.array([[2.0, 0.7, -0.4], [-0.3, -1.1, 0.5], [0.9, 0.2, 0.6]])[:dim, :dim] * 1e-3
    body = make_body(mesh, plane=plane)
    state = State.rest(body).evolve(u=affine_field(mesh.points, G, np.full(dim, 0.01)))
    pair = lame(E, NU)
    lam = 2 * pair.lam * pair.mu / (pair.lam + 2 * pair.mu) if plane == "stress" else pair.lam
    sigma = uniform_stress_tensor(G, lam, pair.mu)
    stress = element_stress(body, state)
    expected = np.broadcast_to(voigt_of_stress(sigma), stress.shape)
    np.testing.assert_allclose(stress, expected, rtol=0, atol=1e-10 * np.abs(sigma).max())

    full = np.zeros((3, 3))
    full[:dim, :dim] = sigma
    if dim == 2 and plane == "strain":
        full[2, 2] = pair.lam * np.trace(G)
    vm = von_mises(body, state)
    assert vm.shape == (mesh.n_cells,)
    np.testing.assert_allclose(vm, von_mises_of_tensor(full), rtol=1e-12)


def test_element_stress_sums_spring_and_mode_terms():
    """Standard linear solid with u = G1 x and mode variable zeta = G2 x: the spring sees u
    with (E_inf, nu), the Maxwell mode's force is k_1 zeta with (E1, nu)."""
    mesh = box((0.3, 0.2, 0.1), (3, 3, 2))
    body = make_body(mesh, material=StandardLinearSolid(E, 2 * E, 5e4, NU))
    G1 = 1e-3 * np.array([[1.0, 0.2, 0.0], [0.0, -0.5, 0.3], [0.1, 0.0, 0.4]])
    G2 = 1e-3 * np.array([[-0.2, 0.0, 0.6], [0.3, 0.8, 0.0], [0.0, -0.1, -0.3]])
    u = affine_field(mesh.points, G1, 0.0)
    zeta = affine_field(mesh.points, G2, 0.0)[None, :]
    state = State.rest(body).evolve(u=u, zeta=zeta)
    e_inf, e_1 = lame(E, NU), lame(2 * E, NU)
    sigma = uniform_stress_tensor(G1, e_inf.lam, e_inf.mu) + uniform_stress_tensor(
        G2, e_1.lam, e_1.mu
    )
    stress = element_stress(body, state)
    np.testing.assert_allclose(
        stress,
        np.broadcast_to(voigt_of_stress(sigma), stress.shape),
        rtol=0,
        atol=1e-10 * np.abs(sigma).max(),
    )


def test_recorded_stress_fields_equal_the_outputs_of_the_recorded_states():
    """Simulation.run(record=...) of derived fields equals softmj.core.outputs applied to the
    same states (recomputed here from the recorded u and w)."""
    from softmj import KelvinVoigt, Simulation, rectangle
    from softmj.core import outputs
    from softmj.core.body import Body
    from softmj.core.problem import State

    body = Body(
        mesh=rectangle(0.1, 0.1, 4, 4),
        material=KelvinVoigt(1e5, 50.0, 0.3),
        density=1000.0,
        thickness=0.01,
    )
    sim = Simulation(body, dt=1e-3, gravity=(0.0, -9.81))
    sim.fix("base", [0, 1, 2, 3])
    records = sim.run(until=0.02, record=("u", "stress", "von_mises", "strain"))
    u = records.array("u")
    assert records.array("stress").shape == (len(records.t), body.mesh.n_cells, 3)
    last = State(sim.state.t, sim.state.step, u[-1], sim.state.v, sim.state.w, sim.state.zeta)
    np.testing.assert_array_equal(records.array("strain")[-1], outputs.element_strain(body, u[-1]))
    np.testing.assert_array_equal(records.array("stress")[-1], outputs.element_stress(body, last))
    np.testing.assert_array_equal(records.array("von_mises")[-1], outputs.von_mises(body, last))
    assert np.all(records.array("von_mises")[1:].max(axis=1) > 0)
