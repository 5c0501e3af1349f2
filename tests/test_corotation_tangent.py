"""The consistent tangent of corotational element forces (`softmj.core.corotation_tangent`)
and of the corotational step (`softmj.core.integrators.corotational_newton`).

Expected values: central differences of forces computed here from scratch (an SVD polar
decomposition and Hooke's law in the element's frame), the objectivity of the element force
(f(Q x) = Q f(x), so an infinitesimal rigid rotation W x changes f by W f), and the symmetry
of a Hessian (a spring's force is the gradient of its energy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softmj.core import meshgen
from softmj.core.body import Body
from softmj.core.corotation_tangent import DENOMINATOR_FLOOR, ElementTangent, tensor, voigt
from softmj.core.fem import lame_operators
from softmj.core.integrators import corotational_newton
from softmj.core.integrators.corotational import TurningSystem, _Sweeps
from softmj.core.integrators.corotational_newton import (
    step_tangent,
    step_tangent_data_numpy,
    theta_stress,
)
from softmj.core.integrators.implicit import Implicit
from softmj.core.integrators.theta_rule import ModeCoefficients
from softmj.core.rheology import Dashpot, Material, MaxwellBranch, Spring, lame
from softmj.core.simulation import Simulation
from softmj.errors import SolverError

LAM, MU = 2.0, 1.5


def polar(F: np.ndarray) -> np.ndarray:
    """The rotation of F's SVD with a reflection moved into the smallest singular value."""
    U, _, Vt = np.linalg.svd(F)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        U[:, -1] *= -1
    return U @ Vt


class Element:
    """One simplex with rest corners X (d + 1, d), Hooke's law (LAM, MU) on its co-rotated
    strain plus a stress fixed in its frame."""

    def __init__(self, X: np.ndarray, frame_stress: np.ndarray) -> None:
        d = X.shape[1]
        edges = (X[1:] - X[:1]).T
        inverse = np.linalg.inv(edges)
        self.g = np.concatenate([-inverse.sum(0, keepdims=True), inverse], 0)
        self.V = abs(np.linalg.det(edges)) / math.factorial(d)
        self.d, self.frame_stress = d, frame_stress

    def state(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The corner forces V R sigma g_a (flattened), R, F and sigma at corners x."""
        d = self.d
        F = x.T @ self.g
        R = polar(F)
        identity = np.r_[np.ones(d), np.zeros(self.frame_stress.size - d)]
        strain = voigt(R.T @ F) - identity
        I_lam, I_mu = lame_operators(d)
        sigma = LAM * I_lam @ strain + MU * I_mu @ strain + self.frame_stress
        return (self.V * (R @ tensor(sigma, d) @ self.g.T).T).ravel(), R, F, sigma

    def tangent(self, x: np.ndarray) -> np.ndarray:
        _, R, F, sigma = self.state(x)
        t = ElementTangent(R[None], F[None], self.g[None])
        V = np.array([self.V])
        return (t.geometric(V, sigma[None]) + t.material(V, np.array([[LAM, MU]])))[0]

    def differences(self, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
        n = x.size
        out = np.zeros((n, n))
        for c in range(n):
            dx = np.zeros(n)
            dx[c] = h
            plus = self.state(x + dx.reshape(x.shape))[0]
            minus = self.state(x - dx.reshape(x.shape))[0]
            out[:, c] = (plus - minus) / (2 * h)
        return out


def configuration(d: int, inverted: bool, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rest corners (a unit-size simplex) and current ones x = Q G X + c, G a random
    stretch-and-shear, reflected (det F < 0) if `inverted`."""
    rng = np.random.default_rng(seed)
    X = np.vstack([np.zeros(d), np.eye(d)]) + 0.1 * rng.standard_normal((d + 1, d))
    Q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    Q[:, 0] *= np.sign(np.linalg.det(Q))  # a rotation
    G = np.eye(d) + 0.2 * rng.standard_normal((d, d))
    if inverted:
        G = G @ np.diag([1.0] * (d - 1) + [-0.5])
    return X, X @ (Q @ G).T + 0.3


@pytest.mark.parametrize("inverted", [False, True])
@pytest.mark.parametrize("d", [2, 3])
def test_the_element_tangent_is_the_derivative_of_the_element_force(d, inverted):
    """Against central differences (h = 1e-6 on a unit element: truncation ~1e-12), with a
    stress fixed in the element's frame (Maxwell memory) and for an inverted element."""
    X, x = configuration(d, inverted)
    element = Element(X, frame_stress=np.linspace(-0.3, 0.4, 3 if d == 2 else 6))
    F = x.T @ element.g
    assert (np.linalg.det(F) < 0) == inverted
    K, reference = element.tangent(x), element.differences(x)
    assert np.abs(K - reference).max() <= 1e-7 * np.abs(reference).max()


@pytest.mark.parametrize("d", [2, 3])
def test_a_spring_tangent_is_symmetric_and_a_frame_stress_makes_it_unsymmetric(d):
    """A spring's force is the gradient of V eps.D eps / 2, so its tangent is a Hessian;
    a stress fixed in the frame that does not commute with the stretch has no potential."""
    X, x = configuration(d, False, seed=1)
    spring = Element(X, frame_stress=np.zeros(3 if d == 2 else 6)).tangent(x)
    assert np.abs(spring - spring.T).max() <= 1e-12 * np.abs(spring).max()
    memory = Element(X, frame_stress=np.linspace(-0.3, 0.4, 3 if d == 2 else 6)).tangent(x)
    assert np.abs(memory - memory.T).max() > 1e-3 * np.abs(memory).max()


@pytest.mark.parametrize("d", [2, 3])
def test_an_infinitesimal_rigid_rotation_turns_the_force_with_it(d):
    """f(Q x) = Q f(x) for every rotation Q, so K (W x) = W f for W skew (Q = exp(s W))."""
    X, x = configuration(d, False, seed=2)
    element = Element(X, frame_stress=np.linspace(-0.3, 0.4, 3 if d == 2 else 6))
    W = np.zeros((d, d))
    W[1, 0], W[0, 1] = 1.0, -1.0
    if d == 3:
        W[2, 0], W[0, 2], W[2, 1], W[1, 2] = 0.5, -0.5, -0.7, 0.7
    f = element.state(x)[0].reshape(-1, d)
    turned = element.tangent(x) @ (x @ W.T).ravel()
    np.testing.assert_allclose(turned, (f @ W.T).ravel(), rtol=0, atol=1e-12 * np.abs(f).max())


@pytest.mark.parametrize("d", [2, 3])
def test_the_tangent_of_an_element_where_the_rotation_flips_stays_finite(d):
    """F = diag(1, ..., 1, -1): singular values all 1, the reflection moved into the last,
    so S = diag(1, ..., 1, -1) and the denominator s_1 + s_d of the rotation's derivative is
    zero (the rotation flips there). The floor keeps every entry finite and of the size of
    (force / DENOMINATOR_FLOOR) at most."""
    X = np.vstack([np.zeros(d), np.eye(d)])
    x = X @ np.diag([1.0] * (d - 1) + [-1.0])
    element = Element(X, frame_stress=np.zeros(3 if d == 2 else 6))
    K = element.tangent(x)
    force, R, F, sigma = element.state(x)
    assert np.all(np.isfinite(K))
    scale = element.V * np.abs(tensor(sigma, d)).max() * np.abs(element.g).max() ** 2
    assert np.abs(K).max() <= scale / DENOMINATOR_FLOOR * 10


def mid_step(
    body: Body, theta: float, seed: int, squash: float = 0.0
) -> tuple[_Sweeps, np.ndarray]:
    """A step of `body` (dt = 1e-2 s, theta) from a random state (displacements of 2 % of
    the size, memory, velocities; the last coordinate of every node scaled by -squash if
    given, which inverts elements) at a random w, after one element pass there."""
    rng = np.random.default_rng(seed)
    sim = Simulation(body, dt=1e-2, integrator="implicit")
    size = float(np.ptp(body.mesh.points, axis=0).max())
    u = 0.02 * size * rng.standard_normal(body.n_dofs)
    if squash:
        points = body.mesh.points
        u.reshape(points.shape)[:, -1] += -(1.0 + squash) * points[:, -1]
    zeta = 1e-2 * rng.standard_normal(sim.state.zeta.shape)
    state = sim.state.evolve(u=u, v=rng.standard_normal(body.n_dofs), zeta=zeta)
    system = TurningSystem(
        np.arange(body.n_dofs), body.n_dofs, 1e-2 * theta, "test", body.mass_matrix()
    )
    modes = ModeCoefficients.of(body.mode_taus, 1e-2, theta)
    sweeps = _Sweeps(theta, system, sim.problem, state, 1e-2, modes, "newton")
    w = rng.standard_normal(body.n_dofs)
    sweeps.evaluate(w, None)
    return sweeps, w


def mixed(dim: int, kinematics: str = "corotational") -> Body:
    """A small body of a spring, a dashpot and a Maxwell branch (2D: plane strain slab)."""
    branches = (
        Spring(k=lame(1e5, 0.3)),
        Dashpot(c=lame(50.0, 0.3)),
        MaxwellBranch(k=lame(5e4, 0.3), c=lame(5e2, 0.3)),
    )
    material = Material(branches, name="mixed")
    if dim == 2:
        mesh = meshgen.rectangle(0.1, 0.1, 4, 4, diagonal="alternating")
        return Body(
            mesh=mesh, material=material, density=1e3, thickness=0.01, kinematics=kinematics
        )
    mesh = meshgen.box((0.1, 0.1, 0.1), (3, 3, 3))
    return Body(mesh=mesh, material=material, density=1000.0, kinematics=kinematics)


@pytest.mark.parametrize("theta", [1.0, 0.5])
def test_the_step_tangent_is_the_derivative_of_the_step_residual(theta):
    """For a free 3D body of a spring, a dashpot and a Maxwell branch mid-motion, -T of the
    step (`step_tangent`) is the derivative of its residual G(w) by central differences,
    under backward Euler and the trapezoid (whose rate stresses see the end's strain)."""
    body = mixed(3)
    sweeps, w = mid_step(body, theta, seed=3)
    R = body.corotation.rotations(sweeps.state.u + sweeps.hth * w)[0]
    T = step_tangent(sweeps, w, R, theta_stress(sweeps)).toarray()
    h = 1e-6
    for c in np.random.default_rng(4).choice(body.n_dofs, 12, replace=False):
        dw = np.zeros(body.n_dofs)
        dw[c] = h
        plus = sweeps.evaluate(w + dw, None)[1]
        minus = sweeps.evaluate(w - dw, None)[1]
        derivative = -(plus - minus) / (2 * h)
        assert np.abs(T[:, c] - derivative).max() <= 1e-6 * np.abs(T[:, c]).max()


@pytest.mark.parametrize("squash", [0.0, 0.5, 2.5])
@pytest.mark.parametrize("theta", [1.0, 0.5])
@pytest.mark.parametrize("dim", [2, 3])
def test_the_compiled_step_tangent_is_its_numpy_twin(dim, theta, squash):
    """`step_tangent`'s kernel against `step_tangent_data_numpy`, on random states and on
    states with inverted elements (every node's last coordinate mirrored and scaled by 0.5,
    where tr S I - S stays positive definite, or by 2.5, where it does not: the kernel's
    eigen-decomposition path)."""
    body = mixed(dim)
    sweeps, w = mid_step(body, theta, seed=5, squash=squash)
    u_theta = sweeps.state.u + sweeps.hth * w
    R, inverted = body.corotation.rotations(u_theta)
    assert inverted.any() or not squash
    stress = theta_stress(sweeps)
    compiled = step_tangent(sweeps, w, R, stress).data - body.mass_data
    twin = step_tangent_data_numpy(sweeps, w, R, stress)
    assert np.abs(compiled - twin).max() <= 1e-10 * np.abs(twin).max()


def test_a_newton_step_that_does_not_converge_names_the_body_the_step_and_the_residual(
    monkeypatch,
):
    """With one iteration allowed, a loaded step cannot reach the tolerance (its first
    residual is the whole load): the SolverError says which body, which step, how large."""
    monkeypatch.setattr(corotational_newton, "MAX_ITERATIONS", 1)
    mesh = meshgen.rectangle(0.2, 0.05, 9, 3)
    body = Body(
        mesh=mesh,
        material=Material((Spring(k=lame(1e5, 0.3)),), name="spring"),
        density=1e3,
        thickness=0.01,
        kinematics="corotational",
        name="slab",
    )
    sim = Simulation(body, dt=1e-2, gravity=(0.0, -9.81), integrator=Implicit(rotations="newton"))
    sim.fix("left", np.flatnonzero(np.isclose(mesh.points[:, 0], 0.0)))
    with pytest.raises(SolverError) as error:
        sim.step()
    message = str(error.value)
    assert "'slab'" in message and "step 1 " in message and "residual" in message, message


def test_a_first_newton_step_at_rest_gives_contact_its_responses():
    """A body at rest with nothing on it converges before any solve; a contact solve in that
    step still needs the step's responses: W = h theta S^-1 restricted to the contact DOFs,
    symmetric positive definite (the step's S is the mass plus h theta times the stiffness)."""
    mesh = meshgen.rectangle(0.2, 0.05, 9, 3)
    body = Body(
        mesh=mesh,
        material=Material((Spring(k=lame(1e5, 0.3)),), name="spring"),
        density=1e3,
        thickness=0.01,
        kinematics="corotational",
    )
    integrator = Implicit(rotations="newton")
    sim = Simulation(body, dt=1e-2, integrator=integrator)
    blocks = []

    def contact(context) -> np.ndarray:
        blocks.append(np.array(context.delassus(np.arange(4))))
        return np.zeros(body.n_dofs)

    new, _ = integrator.step(sim.problem, sim.state, 1e-2, contact=contact)
    (block,) = blocks
    assert np.abs(block - block.T).max() <= 1e-12 * np.abs(block).max()
    assert np.linalg.eigvalsh(block).min() > 0.0
    assert np.abs(new.u).max() == 0.0
