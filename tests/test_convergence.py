"""Mesh convergence of linear triangles on a plane-stress cantilever, against closed forms.

The beam occupies 0 <= x <= L, -D/2 <= y <= D/2, thickness t, and carries a total shear P at
x = L as the parabolic traction of Timoshenko & Goodier's exact solution (Theory of
Elasticity, art. 21, written with the support at x = 0 as in Augarde & Deeks, Finite Elem.
Anal. Des. 44 (2008) 595), with I = t D^3 / 12:

    sigma_xx = -P (L - x) y / I,   sigma_yy = 0,   sigma_xy = P (D^2/4 - y^2) / (2 I),
    u_x = -P y / (6 E I) [(6 L - 3 x) x + (2 + nu)(y^2 - D^2/4)],
    u_y =  P / (6 E I) [3 nu y^2 (L - x) + (4 + 5 nu) D^2 x / 4 + (3 L - x) x^2].

Two problems are solved statically with the core's K only (Body with an Elastic material,
K = body.matrix(body.spring_data), supported DOFs eliminated, scipy spsolve):

* "exact support": u prescribed at x = 0 from the closed form. The FE solution converges to the
  closed form itself, so its errors are measured against it directly: energy norm O(h),
  L2 displacement and tip deflection O(h^2) for P1 triangles.
* "clamped": u = 0 on the whole edge x = 0. No closed form has exactly this support, so the
  rate is measured on the FE sequence itself (Richardson), and the extrapolated tip deflection
  is compared with Timoshenko beam theory and with the closed form above.

All meshes are `rectangle(..., "crossed")` (or "alternating") refined by halving h with the
aspect ratio kept, L / D = 4 and n_x = 16, 32, 64, 128 elements along L.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from softmj.core.body import Body
from softmj.core.meshgen import rectangle
from softmj.core.outputs import element_strain
from softmj.core.rheology import Elastic

L, D, T = 2.0, 0.5, 0.05  # length, depth, thickness [m]
E, NU, P = 2.0e7, 0.3, 1.0e3  # [Pa], [-], total tip shear [N]
I = T * D**3 / 12.0  # second moment of area [m^4]
assert L == 4 * D
ELEMENTS_ALONG_L = (16, 32, 64, 128)  # elements along D: a quarter of these


def exact_displacement(points: np.ndarray) -> np.ndarray:
    """Timoshenko & Goodier's displacement [m], shape (n, 2), for points (n, 2)."""
    x, y = points[:, 0], points[:, 1]
    ux = -P * y / (6 * E * I) * ((6 * L - 3 * x) * x + (2 + NU) * (y**2 - D**2 / 4))
    uy = (
        P
        / (6 * E * I)
        * (3 * NU * y**2 * (L - x) + (4 + 5 * NU) * D**2 * x / 4 + (3 * L - x) * x**2)
    )
    return np.stack([ux, uy], axis=1)


def exact_stress(points: np.ndarray) -> np.ndarray:
    """Timoshenko & Goodier's stress (xx, yy, xy) [Pa], shape (..., 3)."""
    x, y = points[..., 0], points[..., 1]
    sxx = -P * (L - x) * y / I
    return np.stack([sxx, np.zeros_like(sxx), P * (D**2 / 4 - y**2) / (2 * I)], axis=-1)


def plane_stress_D() -> np.ndarray:
    return E / (1 - NU**2) * np.array([[1, NU, 0], [NU, 1, 0], [0, 0, (1 - NU) / 2]])


def exact_strain(points: np.ndarray) -> np.ndarray:
    """Engineering strain (xx, yy, xy) of the exact stress by plane-stress Hooke's law."""
    return exact_stress(points) @ np.linalg.inv(plane_stress_D()).T


def shear_traction(y: np.ndarray) -> np.ndarray:
    """sigma_xy on x = L per unit length of the edge, times the thickness [N/m]."""
    return T * P * (D**2 / 4 - y**2) / (2 * I)


def triangle_rule(n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Collapsed (Duffy) Gauss rule on the unit triangle: barycentrics (q, 3) and weights (q,).

    (s, t) in [0, 1]^2 maps to (s (1 - t), t) with Jacobian (1 - t); n Gauss points a side
    integrate polynomials up to degree 2 n - 2 exactly (6 for n = 4).
    """
    g, w = np.polynomial.legendre.leggauss(n)
    g, w = 0.5 * (g + 1), 0.5 * w
    s, t = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    weights = np.outer(w, w).ravel() * (1 - t)
    xi, eta = s * (1 - t), t
    return np.stack([1 - xi - eta, xi, eta], axis=1), weights


def solve_cantilever(n_along: int, support: str, diagonal: str = "crossed") -> dict:
    """Static P1 solution: K from the body, supported DOFs eliminated, spsolve on the rest."""
    n_across = n_along // 4  # L = 4 D: square grid cells at every level
    mesh = rectangle(L, D, n_along + 1, n_across + 1, diagonal=diagonal, origin=(0.0, -D / 2))
    body = Body(mesh=mesh, material=Elastic(E, NU), density=1.0, thickness=T, plane="stress")
    K = body.matrix(body.spring_data).tocsr()
    points = mesh.points
    # Consistent nodal loads of the parabolic traction: int N_a t_y ds per edge, by Simpson's
    # rule, exact here (linear N_a times quadratic t_y is cubic).
    force = np.zeros(mesh.n_dofs)
    end = np.flatnonzero(np.abs(points[:, 0] - L) < 1e-12)
    end = end[np.argsort(points[end, 1])]
    for a, b in zip(end[:-1], end[1:], strict=True):
        ya, yb = points[a, 1], points[b, 1]
        ty_a, ty_m, ty_b = shear_traction(np.array([ya, 0.5 * (ya + yb), yb]))
        force[2 * a + 1] += (yb - ya) / 6 * (ty_a + 2 * ty_m)
        force[2 * b + 1] += (yb - ya) / 6 * (ty_b + 2 * ty_m)
    supported = np.flatnonzero(np.abs(points[:, 0]) < 1e-12)
    fixed = np.concatenate([2 * supported, 2 * supported + 1])
    u = np.zeros(mesh.n_dofs)
    if support == "exact":
        u[fixed] = exact_displacement(points[supported]).T.ravel()
    free = np.setdiff1d(np.arange(mesh.n_dofs), fixed)
    rhs = force[free] - K[free][:, fixed] @ u[fixed]
    u[free] = spla.spsolve(K[free][:, free].tocsc(), rhs)
    tip = np.flatnonzero((np.abs(points[:, 0] - L) < 1e-12) & (np.abs(points[:, 1]) < 1e-12))
    assert tip.size == 1
    return {"body": body, "u": u, "force": force, "tip": u[2 * tip[0] + 1]}


def error_norms(body: Body, u: np.ndarray) -> tuple[float, float]:
    """Energy norm sqrt(int (e_h - e)^T D (e_h - e) t dA) and L2 norm of u_h - u [m]."""
    mesh = body.mesh
    bary, weights = triangle_rule()
    area = mesh.signed_measures()
    corners = mesh.points[mesh.cells]  # (m, 3, 2)
    quad_points = np.einsum("qa,mad->mqd", bary, corners)
    strain_error = element_strain(body, u)[:, None, :] - exact_strain(quad_points)
    energy = np.einsum(
        "m,q,mqi,ij,mqj->", 2 * area * T, weights, strain_error, plane_stress_D(), strain_error
    )
    u_h = np.einsum("qa,mad->mqd", bary, u.reshape(-1, 2)[mesh.cells])
    u_error = u_h - exact_displacement(quad_points.reshape(-1, 2)).reshape(quad_points.shape)
    l2 = np.einsum("m,q,mqd,mqd->", 2 * area * T, weights, u_error, u_error)
    return math.sqrt(energy), math.sqrt(l2)


def observed_orders(errors: list[float]) -> np.ndarray:
    """log2 of successive error ratios (h halves each level)."""
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


# --- the references themselves ------------------------------------------------------------


def test_closed_form_is_an_elasticity_solution_of_this_problem():
    """Guards the transcription: the displacement's strains (central differences) are Hooke's
    law of the stress, which is in equilibrium, free on y = +-D/2 and sums to P at x = L."""
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(0, L, 20), rng.uniform(-D / 2, D / 2, 20)])
    h = 1e-5
    dx, dy = np.array([h, 0.0]), np.array([0.0, h])
    du_dx = (exact_displacement(p + dx) - exact_displacement(p - dx)) / (2 * h)
    du_dy = (exact_displacement(p + dy) - exact_displacement(p - dy)) / (2 * h)
    strain = np.column_stack([du_dx[:, 0], du_dy[:, 1], du_dy[:, 0] + du_dx[:, 1]])
    np.testing.assert_allclose(strain, exact_strain(p), rtol=0, atol=1e-8 * np.abs(strain).max())
    s_dx = (exact_stress(p + dx) - exact_stress(p - dx)) / (2 * h)
    s_dy = (exact_stress(p + dy) - exact_stress(p - dy)) / (2 * h)
    scale = np.abs(s_dx).max()
    assert np.abs(s_dx[:, 0] + s_dy[:, 2]).max() < 1e-6 * scale  # d sxx/dx + d sxy/dy = 0
    assert np.abs(s_dx[:, 2] + s_dy[:, 1]).max() < 1e-6 * scale  # d sxy/dx + d syy/dy = 0
    edges = np.array([[0.3, D / 2], [1.1, -D / 2]])
    np.testing.assert_allclose(exact_stress(edges)[:, 1:], 0.0, atol=1e-9)
    # Resultant of the end traction by Gauss quadrature (exact for a quadratic): P, no moment.
    g, w = np.polynomial.legendre.leggauss(3)
    y = 0.5 * D * g
    end = exact_stress(np.column_stack([np.full(3, L), y]))
    assert np.sum(0.5 * D * w * T * end[:, 2]) == pytest.approx(P, rel=1e-12)
    assert abs(np.sum(0.5 * D * w * T * end[:, 0] * y)) < 1e-12 * P * D


def test_triangle_rule_integrates_monomials_exactly():
    """int_T xi^a eta^b = a! b! / (a + b + 2)! on the unit triangle, for a + b <= 6."""
    bary, weights = triangle_rule()
    xi, eta = bary[:, 1], bary[:, 2]
    for a in range(7):
        for b in range(7 - a):
            exact = math.factorial(a) * math.factorial(b) / math.factorial(a + b + 2)
            assert np.sum(weights * xi**a * eta**b) == pytest.approx(exact, rel=1e-13)


# --- exact support: errors against the closed form --------------------------------------------


@pytest.fixture(scope="module", params=["crossed", "alternating"])
def exact_support_sequence(request):
    diagonal = request.param
    rows = []
    for n in ELEMENTS_ALONG_L:
        solution = solve_cantilever(n, "exact", diagonal)
        energy, l2 = error_norms(solution["body"], solution["u"])
        tip_exact = exact_displacement(np.array([[L, 0.0]]))[0, 1]
        rows.append((energy, l2, abs(solution["tip"] - tip_exact) / tip_exact))
    return diagonal, np.array(rows)


def test_energy_error_falls_at_first_order(exact_support_sequence):
    _, errors = exact_support_sequence
    orders = observed_orders(errors[:, 0])
    assert np.all(np.diff(errors[:, 0]) < 0)
    assert 0.9 <= orders[-1] <= 1.1, orders


def test_displacement_error_falls_at_second_order(exact_support_sequence):
    diagonal, errors = exact_support_sequence
    for column in (1, 2):  # L2 norm of u_h - u, relative tip deflection error
        orders = observed_orders(errors[:, column])
        assert np.all(np.diff(errors[:, column]) < 0)
        assert 1.8 <= orders[-1] <= 2.2, (diagonal, column, orders)
    assert errors[-1, 2] < 3e-3  # finest tip deflection within 0.3 % of the closed form


# --- clamped support: Richardson on the FE sequence ---------------------------------------------


@pytest.fixture(scope="module")
def clamped_sequence():
    return [solve_cantilever(n, "clamped") for n in ELEMENTS_ALONG_L]


def test_clamped_compliance_grows_under_nested_refinement(clamped_sequence):
    """Nested P1 spaces (crossed squares split into crossed squares) and the same exact load
    functional: the discrete compliance f^T u_h = a(u_h, u_h) can only increase."""
    compliance = [s["force"] @ s["u"] for s in clamped_sequence]
    assert np.all(np.diff(compliance) > 0), compliance
    for s in clamped_sequence:  # every level carries the same total load P
        assert s["force"].sum() == pytest.approx(P, rel=1e-12)


def test_clamped_tip_deflection_converges_at_second_order_to_beam_theory(clamped_sequence):
    """Observed order from the last three levels, p = log2((d1 - d0)/(d2 - d1)), and the
    Richardson limit d2 + (d2 - d1)/(2^p - 1). The clamp's corners carry a weak stress
    singularity, which slows the rate a little below 2 (about 1.9 on these meshes).

    The limit is compared with Timoshenko beam theory,
        delta = P L^3 / (3 E I) + P L / (kappa G A),  kappa = 5/6, G = E / (2 (1 + nu)), A = D t,
    and with the 2D closed form at (L, 0), P L^3/(3 E I) + (4 + 5 nu) P D^2 L / (24 E I),
    both within 1 %; Euler-Bernoulli alone (P L^3 / (3 E I)) is more than 2 % off at L/D = 4.
    """
    tips = np.array([s["tip"] for s in clamped_sequence])
    d0, d1, d2 = tips[-3:]
    p = math.log2((d1 - d0) / (d2 - d1))
    assert 1.7 <= p <= 2.3, (tips, p)
    limit = d2 + (d2 - d1) / (2**p - 1)
    G = E / (2 * (1 + NU))
    bending = P * L**3 / (3 * E * I)
    timoshenko_beam = bending + P * L / (5 / 6 * G * D * T)
    closed_form = bending + (4 + 5 * NU) * P * D**2 * L / (24 * E * I)
    assert limit == pytest.approx(timoshenko_beam, rel=0.01)
    assert limit == pytest.approx(closed_form, rel=0.01)
    assert abs(limit - bending) > 0.02 * bending
