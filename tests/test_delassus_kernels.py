"""The contact solve (softmj.core.delassus, softmj.core.dense) on small random contact problems,
and its compiled kernels (softmj.core.contact_kernels) against their plain twins
(softmj.core.contact_law's numpy functions; the PGS sweep's Python source), to round-off, on
random problems with contacts separated, sticking and sliding, in 2D and 3D, with and
without several contacts on a node."""

from __future__ import annotations

import numpy as np
import pytest

from softmj.core import contact_kernels as kernels
from softmj.core import contact_law as law
from softmj.core import delassus, dense
from softmj.core.delassus import Delassus, contact_frames, local_delassus, newton, solve


def random_frames(rng: np.random.Generator, c: int, d: int) -> np.ndarray:
    """Random orthonormal contact frames (c, d, d), rows (n, t1, t2)."""
    q, r = np.linalg.qr(rng.standard_normal((c, d, d)))
    return np.swapaxes(q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :], 1, 2)


def random_problem(
    rng: np.random.Generator, d: int, c: int, twice: int = 0, condition: float = 1e3
) -> Delassus:
    """A Delassus problem built as softmj.core.contact builds one: a random SPD node
    compliance in random frames; the last `twice` contacts repeat nodes (redundant), with
    normals 45 degrees from the first contact of their node."""
    nodes = np.r_[np.arange(c - twice), rng.choice(c - twice, twice, replace=False)]
    n = (c - twice) * d
    q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    M = (q * np.logspace(0, -np.log10(condition), n)) @ q.T
    dofs = (nodes[:, None] * d + np.arange(d)).ravel()
    frames = random_frames(rng, c, d)
    for j in range(c - twice, c):
        first = frames[nodes[j]]
        frames[j] = first
        frames[j, 0] = (first[0] + first[1]) / np.sqrt(2.0)
        frames[j, 1] = (first[1] - first[0]) / np.sqrt(2.0)
    Wl = local_delassus(0.5 * (M + M.T)[np.ix_(dofs, dofs)], frames)
    y0 = 0.3 * rng.standard_normal((c, d))
    y0[:, 0] -= rng.uniform(0.0, 1.0, c)
    rate = rng.uniform(-0.1, 0.06, c)
    separated = rng.random(c) < 0.15
    y0[separated, 0] += 2.0
    mu = rng.choice([0.0, 0.2, 0.5, 1.0], c)
    return Delassus(Wl, y0, rate, mu, twice > 0)


@pytest.mark.parametrize("d", [2, 3])
def test_local_delassus_is_the_operator_in_the_contact_frames(d: int) -> None:
    """Wl = T W T^T with T block-diagonal, block i the frame of contact i (rows n, t...),
    formed here as a dense matrix product (numpy), an independent computation."""
    rng = np.random.default_rng(d)
    c = 7
    B = rng.standard_normal((c * d, c * d))
    W = B @ B.T
    frames = random_frames(rng, c, d)
    T = np.zeros((c * d, c * d))
    for i in range(c):
        T[i * d : (i + 1) * d, i * d : (i + 1) * d] = frames[i]
    np.testing.assert_allclose(local_delassus(W, frames), T @ W @ T.T, rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("d", [2, 3])
def test_kept_local_operator_is_the_operator_made_afresh_to_the_bit(d: int) -> None:
    """The operator a solver keeps between solves of the same block (`_local_operator`):
    unchanged, after two contacts' normals moved, and for another block, it is
    `local_delassus` of `contact_frames` made afresh, bit for bit; kept (the same arrays)
    only for the same block and normals."""
    rng = np.random.default_rng(40 + d)
    c = 12
    B = rng.standard_normal((c * d, c * d))
    W, other = B @ B.T, B.T @ B

    def normals() -> np.ndarray:
        n = rng.standard_normal((c, d))
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    local = delassus.LocalMemo()
    normal = normals()
    last = None
    for block, kept, change in (
        (W, False, 0),
        (W, True, 0),
        (W, True, 2),
        (other, False, 0),
    ):
        normal = normal.copy()
        moved = rng.choice(c, change, replace=False)
        normal[moved] = normals()[moved]
        frames, Wl = delassus._local_operator(block, normal, kept, local)
        assert (Wl is last) == (kept and change == 0)
        last = Wl
        expected_frames = contact_frames(normal)
        np.testing.assert_array_equal(frames, expected_frames)
        np.testing.assert_array_equal(Wl, local_delassus(block, expected_frames))


def check_solution(local: Delassus, p: np.ndarray, tol: float) -> None:
    """Signorini and Coulomb at forces p, to tol [m/s] in velocity."""
    y = local.velocity(p)
    gap_rate = y[:, 0] + local.rate
    assert p[:, 0].min() >= 0.0 and gap_rate.min() > -tol
    assert np.minimum(local.wnn * p[:, 0], np.abs(gap_rate)).max() < tol
    assert np.all(np.linalg.norm(p[:, 1:], axis=1) <= local.mu * p[:, 0] * (1 + 1e-12))
    assert local.residual(p, y).max() < tol


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("twice", [0, 3])
def test_solve_cold_then_warm(d: int, twice: int) -> None:
    """Cold: PGS with the Newton polish converges; warm from that solution: no sweep, the
    first Newton step returns it."""
    rng = np.random.default_rng(10 * d + twice)
    for _ in range(5):
        local = random_problem(rng, d, 20, twice)
        p, sweeps, steps, residual = solve(local, np.zeros((20, d)), 1e-10, 2000, 25, False)
        assert residual <= 1e-10 and sweeps > 0
        scale = max(np.abs(local.y0).max(), np.abs(local.rate).max())
        check_solution(local, p, 1e-9 * scale)
        warm, sweeps, steps, residual = solve(local, p.copy(), 1e-10, 2000, 25, True)
        assert sweeps == 0 and steps == 1 and residual <= 1e-10
        np.testing.assert_allclose(warm, p, rtol=0.0, atol=1e-8 * np.abs(p).max())


@pytest.mark.parametrize("d", [2, 3])
def test_plain_pgs_and_newton_agree(d: int) -> None:
    """PGS alone (no polish) and Newton from zero reach the same forces."""
    rng = np.random.default_rng(d)
    local = random_problem(rng, d, 12, condition=10.0)
    zero = np.zeros((12, d))
    pgs, sweeps, steps, residual = solve(local, zero.copy(), 1e-12, 5000, 10**9, False)
    assert steps == 0 and residual <= 1e-12
    p, y, worst, steps = newton(local, zero, local.velocity(zero), np.inf, 0.0)
    assert 1 <= steps <= delassus.NEWTON_STEPS and worst < 1e-12 * np.abs(local.y0).max()
    np.testing.assert_allclose(p, pgs, rtol=0.0, atol=1e-9 * np.abs(p).max())
    np.testing.assert_allclose(y, local.velocity(p), rtol=0.0, atol=1e-12)


def test_residual_and_projection() -> None:
    """The residual is that of its definition, and projection puts forces in their cones."""
    rng = np.random.default_rng(3)
    for d in (2, 3):
        local = random_problem(rng, d, 15)
        p = rng.standard_normal((15, d))
        y = local.velocity(p)
        np.testing.assert_allclose(y, local.y0 + (local.Wl @ p.ravel()).reshape(15, d))
        z = p[:, 1:] - y[:, 1:] / local.alpha[:, None]
        norm = np.linalg.norm(z, axis=1)
        shrink = np.minimum(local.mu * p[:, 0] / np.where(norm > 0, norm, 1.0), 1.0)
        expected = np.hypot(
            np.minimum(local.wnn * p[:, 0], y[:, 0] + local.rate),
            local.alpha * np.linalg.norm(p[:, 1:] - z * shrink[:, None], axis=1),
        )
        np.testing.assert_allclose(local.residual(p, y), expected, rtol=1e-14)
        projected = p.copy()
        assert local.project(projected) and not local.project(projected.copy())
        radius = local.mu * np.maximum(p[:, 0], 0.0)
        assert np.all(projected[:, 0] == np.maximum(p[:, 0], 0.0))
        assert np.all(np.linalg.norm(projected[:, 1:], axis=1) <= radius * (1 + 1e-15))


def test_singular_newton_matrix_falls_back_to_pgs() -> None:
    """Two contacts on the same DOFs but not flagged redundant: the LU meets a singular
    matrix, newton_step raises, and solve goes on with PGS."""
    Wl = np.kron(np.ones((2, 2)), np.eye(2))
    local = Delassus(Wl, -np.ones((2, 2)), np.zeros(2), np.ones(2), False)
    with pytest.raises(np.linalg.LinAlgError):
        local.newton_step(np.zeros((2, 2)), local.velocity(np.zeros((2, 2))))
    p, sweeps, steps, residual = solve(local, np.zeros((2, 2)), 1e-10, 100, 25, True)
    assert steps == 0 and sweeps == 1 and residual == 0.0
    np.testing.assert_allclose(local.velocity(p)[:, 0], 0.0, atol=1e-15)


def test_sweep_constants_are_the_tangential_blocks_eigenpairs_and_floored_inverse() -> None:
    """Per contact: the coupling of the tangential rows to the normal force, the tangential
    block (upper triangle), the eigenpairs of its symmetric part (checked against it) and the
    inverse of that part with its eigenvalues floored (checked with np.linalg.inv)."""
    rng = np.random.default_rng(4)
    local = random_problem(rng, 3, 9)
    constants = delassus.sweep_constants(local.Wl, 3, local.floor)
    for i, con in enumerate(constants):
        s = 3 * i
        block = local.Wl[s + 1 : s + 3, s + 1 : s + 3]
        symmetric = 0.5 * (block + block.T)
        np.testing.assert_array_equal(con[[0, 1]], local.Wl[[s + 1, s + 2], s])
        np.testing.assert_array_equal(con[[5, 6, 7]], block[[0, 0, 1], [0, 1, 1]])
        vectors = np.array([[con[10], con[11]], [con[12], con[13]]])
        np.testing.assert_allclose(symmetric @ vectors, vectors * con[[8, 9]], atol=1e-14)
        np.testing.assert_allclose(vectors.T @ vectors, np.eye(2), atol=1e-15)
        inverse = np.linalg.inv(symmetric)
        np.testing.assert_allclose(con[[2, 3, 4]], inverse[[0, 0, 1], [0, 1, 1]], rtol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_newton_step_converges_quadratically(d: int) -> None:
    """From near the solution (same statuses, and small forces on separated contacts) one
    step is exact in 2D (the equations are then linear) and squares the error in 3D."""
    rng = np.random.default_rng(20 + d)
    for _ in range(5):
        local = random_problem(rng, d, 20)
        exact = solve(local, np.zeros((20, d)), 1e-12, 2000, 25, False)[0]
        for _ in range(3):
            exact = local.newton_step(exact, local.velocity(exact))
        separated = exact[:, 0] == 0.0
        assert separated.any() and not separated.all()
        size = np.abs(exact).max()
        for eps in (1e-5, 1e-7):
            start = exact + eps * size * rng.standard_normal(exact.shape)
            step = local.newton_step(start, local.velocity(start))
            error = np.abs(step - exact).max() / size
            assert error < (1e-13 if d == 2 else 200 * eps**2 + 1e-13), (eps, error)


def test_planar_newton_step_with_sliding_contacts_solves_the_linearized_equations() -> None:
    """In 2D the Newton step (which eliminates each sliding contact's tangential force) gives
    the forces that solve the step's linear equations, set up here in numpy as the
    docstrings state them: separated contacts (augmented zn <= 0) carry none; the others
    keep y_n + rate = 0; sticking ones y_t = 0; sliding ones (|zt| > mu zn) p_t = mu s zn,
    s = sign zt, with zn = p_n - (y_n + rate)/wnn; solved by np.linalg.solve. Sliding forces
    end on the cone's edge."""
    rng = np.random.default_rng(11)
    seen = np.zeros(3, int)
    for _ in range(6):
        local = random_problem(rng, 2, 16)
        p = np.abs(rng.standard_normal((16, 2))) * [1.0, 0.5] * rng.choice([1, -1], (16, 1))
        p[:, 0] = np.abs(p[:, 0])
        y = local.velocity(p)
        zn = p[:, 0] - (y[:, 0] + local.rate) / local.wnn
        zt = p[:, 1] - y[:, 1] / local.alpha
        separated = zn <= 0.0
        sliding = ~separated & ((local.mu * zn <= 0.0) | (np.abs(zt) > local.mu * zn))
        seen += [separated.sum(), sliding.sum(), (~separated & ~sliding).sum()]
        on = np.flatnonzero(~separated)
        unknowns = (on[:, None] * 2 + [0, 1]).ravel()
        rows, rhs = [], []
        for i in on:  # the equations, linear in the new forces (on contacts only)
            normal = local.Wl[2 * i, unknowns]
            rows.append(normal)
            rhs.append(-local.y0[i, 0] - local.rate[i])
            if sliding[i]:  # p_t - mu s (p_n - (Wl[n] p + y0_n + rate)/wnn) = 0
                slope = local.mu[i] * np.sign(zt[i])
                row = slope / local.wnn[i] * normal
                row[np.flatnonzero(unknowns == 2 * i)] -= slope
                row[np.flatnonzero(unknowns == 2 * i + 1)] += 1.0
                rows.append(row)
                rhs.append(-slope / local.wnn[i] * (local.y0[i, 0] + local.rate[i]))
            else:
                rows.append(local.Wl[2 * i + 1, unknowns])
                rhs.append(-local.y0[i, 1])
        expected = np.zeros((16, 2))
        expected.ravel()[unknowns] = np.linalg.solve(np.array(rows), np.array(rhs))
        step = local.newton_step(p, y)
        size = np.abs(expected).max()
        np.testing.assert_allclose(step, expected, rtol=0, atol=1e-11 * size)
        slopes = local.mu[sliding] * np.sign(zt[sliding])
        np.testing.assert_allclose(step[sliding, 1], slopes * step[sliding, 0], atol=1e-15 * size)
    assert (seen >= 6).all(), seen  # every status met, several times


def test_pgs_sweep_solves_a_decoupled_contact() -> None:
    """One 3D contact whose normal and tangential rows are decoupled: one sweep gives its
    exact forces, sticking (y = 0) or sliding (p_t = -mu p_n y_t/|y_t|)."""
    T = np.array([[2.0, 0.7], [0.7, 1.0]])
    Wl = np.zeros((3, 3))
    Wl[0, 0], Wl[1:, 1:] = 0.5, T
    y0 = np.array([[-1.0, 0.3, -0.8]])
    for mu, sticks in ((10.0, True), (0.1, False)):
        local = Delassus(Wl, y0, np.zeros(1), np.array([mu]), False)
        p, y = np.zeros((1, 3)), y0.copy()
        constants = delassus.sweep_constants(Wl, 3, local.floor)
        kernels.pgs_sweep(
            np.ascontiguousarray(Wl.T), local.rate, local.mu, local.wnn, constants, p, y
        )
        np.testing.assert_allclose(y, local.velocity(p), atol=1e-15)
        assert p[0, 0] == 2.0 and abs(y[0, 0]) < 1e-15
        if sticks:
            np.testing.assert_allclose(y[0, 1:], 0.0, atol=1e-15)
        else:
            slip = y[0, 1:] / np.linalg.norm(y[0, 1:])
            np.testing.assert_allclose(p[0, 1:], -mu * p[0, 0] * slip, atol=1e-14)


def test_contact_frames_are_right_handed_orthonormal_with_the_normal_first() -> None:
    """Rows (n, t) in 2D and (n, t1, t2) in 3D: orthonormal, n first, det +1; in 3D t1 is
    n x e for e the axis of n's smallest component (the first on a tie), normalized."""
    rng = np.random.default_rng(5)
    for d in (2, 3):
        normal = rng.normal(size=(200, d))
        if d == 3:
            normal[:3] = [[0.0, 0.0, 1.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0]]
        normal /= np.linalg.norm(normal, axis=1)[:, None]
        frames = contact_frames(normal)
        eye = np.broadcast_to(np.eye(d), frames.shape)
        np.testing.assert_allclose(frames @ frames.transpose(0, 2, 1), eye, atol=1e-15)
        np.testing.assert_array_equal(frames[:, 0], normal)
        np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-14)
        if d == 3:
            axis = np.eye(3)[np.argmin(np.abs(normal), axis=1)]
            t1 = np.cross(normal, axis)
            t1 /= np.linalg.norm(t1, axis=1)[:, None]
            np.testing.assert_allclose(frames[:, 1], t1, atol=1e-15)


def _solved(A: np.ndarray, b: np.ndarray, symmetric: bool, key: np.ndarray, memo) -> np.ndarray:
    """`solve_on_memo` on a copy of b."""
    x = b.copy()
    assert dense.solve_on_memo(np.ascontiguousarray(A), x, symmetric, key, memo)
    return x


def test_newton_solves_factor_anew_with_cholesky_or_lu_and_match_numpy() -> None:
    """The Newton steps' dense solve, with no factor kept: a symmetric positive definite
    matrix is factored by Cholesky, an indefinite or unsymmetric one by LU, and each gives
    np.linalg.solve's answer (LAPACK's LU with partial pivoting, an independent solve)."""
    rng = np.random.default_rng(31)
    for m in (1, 7, 56):
        B = rng.standard_normal((m, m))
        spd = B @ B.T + m * np.eye(m)
        indefinite = spd - 2.0 * np.linalg.eigvalsh(spd).max() * np.eye(m)
        unsymmetric = spd + 0.3 * m * rng.standard_normal((m, m))
        b = rng.standard_normal(m)
        key = np.arange(m, dtype=np.int64)
        for A, symmetric, kind in (
            (spd, True, dense.CHOLESKY),
            (indefinite, True, dense.LU),
            (unsymmetric, False, dense.LU),
        ):
            memo = dense.factor_memo()
            kept = A.copy()
            x = _solved(A, b, symmetric, key, memo)
            np.testing.assert_allclose(x, np.linalg.solve(kept, b), rtol=1e-10, atol=1e-12)
            np.testing.assert_array_equal(A, kept)
            assert (memo.size, memo.kind, memo.factored) == (m, kind, 1)


def _factored_spd(m: int, seed: int):
    """A random SPD matrix A (m, m), a right-hand side, a key and a memo holding A's factor
    (made by one solve), and a random perturbation direction E."""
    rng = np.random.default_rng(seed)
    B = rng.standard_normal((m, m))
    A = B @ B.T + m * np.eye(m)
    b = rng.standard_normal(m)
    key = np.arange(m, dtype=np.int64)
    memo = dense.factor_memo()
    _solved(A, b, True, key, memo)
    return A, b, key, memo, rng.standard_normal((m, m))


def _assert_solved_to_backward_error(A: np.ndarray, b: np.ndarray, x: np.ndarray) -> None:
    """x solves A x = b as np.linalg.solve does, to the memo's backward error."""
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10, atol=1e-13)
    residual = np.abs(b - A @ x).max()
    scale = np.abs(A).sum(axis=1).max() * np.abs(x).max() + np.abs(b).max()
    assert residual <= dense.LAGGED_BACKWARD_ERROR * scale


def test_newton_solves_reuse_the_kept_factor_while_key_and_matrix_stay_close() -> None:
    """A factor kept for the same key serves the same matrix (exact to round-off) and a
    matrix moved a little (iterative refinement to a backward error below 1e-13) without
    being factored again; a matrix moved far, or another key, is factored anew. Checked
    against np.linalg.solve, and by the memo's counts of refined solves and factorizations.
    Below LAGGED_MIN_UNKNOWNS unknowns every matrix is factored anew."""
    small = dense.LAGGED_MIN_UNKNOWNS - 1
    A, b, key, memo, _ = _factored_spd(small, seed=5)
    _assert_solved_to_backward_error(A, b, _solved(A, b, True, key, memo))
    assert (memo.refined, memo.factored) == (0, 2)
    m = dense.LAGGED_MIN_UNKNOWNS + 32
    A, b, key, memo, E = _factored_spd(m, seed=5)
    for refined, moved in enumerate((A, A + 1e-8 * (E + E.T), A + 1e-3 * (E + E.T)), 1):
        _assert_solved_to_backward_error(moved, b, _solved(moved, b, True, key, memo))
        assert (memo.refined, memo.factored) == (refined, 1)  # refined on the old
    far = A + 0.5 * m * np.eye(m)
    np.testing.assert_allclose(_solved(far, b, True, key, memo), np.linalg.solve(far, b))
    assert (memo.refined, memo.factored) == (3, 2)  # factored anew
    other = key[::-1].copy()
    np.testing.assert_allclose(_solved(far, b, True, other, memo), np.linalg.solve(far, b))
    assert (memo.refined, memo.factored) == (3, 3)
    np.testing.assert_array_equal(memo.key, other)  # the new factor is kept for its key


def test_newton_solve_refines_on_the_kept_factor_while_that_costs_less_than_a_new_one() -> None:
    """A matrix moved so far that each correction gains only a factor 3-10 (the contraction
    rate, the spectral radius of I - A0^-1 A, computed with numpy) is still solved on the
    kept factor when the corrections this takes are fewer than m / 20 (cheaper than factoring
    anew), to the same backward error; one moved past LAGGED_RATE is factored anew."""
    m = 320
    A, b, key, memo, E = _factored_spd(m, seed=11)
    for scale, refined in ((1.5, True), (6.0, False)):
        moved = A + scale * (E + E.T)
        rate = np.abs(np.linalg.eigvals(np.eye(m) - np.linalg.solve(A, moved))).max()
        assert (0.1 < rate < dense.LAGGED_RATE) if refined else rate > dense.LAGGED_RATE
        factored = memo.factored
        _assert_solved_to_backward_error(moved, b, _solved(moved, b, True, key, memo))
        assert memo.factored == factored + (not refined)


def test_newton_solve_of_a_singular_matrix_reports_it_and_keeps_no_factor() -> None:
    """A singular matrix (not positive definite, and a zero pivot in LU): reported, the
    right-hand side untouched and no factor kept (the next solve factors afresh)."""
    A = np.ones((3, 3))
    b = np.array([1.0, 2.0, 3.0])
    memo = dense.factor_memo()
    x = b.copy()
    assert not dense.solve_on_memo(A, x, True, np.arange(3, dtype=np.int64), memo)
    np.testing.assert_array_equal(x, b)
    assert memo.kind == dense.NO_FACTOR


CASES = [(d, twice) for d in (2, 3) for twice in (0, 3)]


def random_state(rng: np.random.Generator, local: delassus.Delassus) -> tuple:
    """Random forces (some outside their cones, some separated with a force) and their
    velocities."""
    p = rng.standard_normal(local.shape)
    p[rng.random(local.shape[0]) < 0.2] = 0.0
    return p, local.velocity(p)


def law_arguments(local: delassus.Delassus, p: np.ndarray, y: np.ndarray) -> tuple:
    return p, y, local.rate, local.mu, local.wnn, local.alpha


@pytest.mark.parametrize("d", [2, 3])
def test_frame_and_local_operator_kernels_are_their_numpy_twins(d: int) -> None:
    """The same frames to round-off (normals along the axes and on the ties included) and
    the same local operator to round-off, of a read-only block as the integrator gives."""
    rng = np.random.default_rng(70 + d)
    normal = rng.standard_normal((40, d))
    normal[:4] = np.eye(d)[rng.integers(0, d, 4)] * rng.choice([-1.0, 1.0], (4, 1))
    normal[4:6] = 1.0
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    frames = kernels.contact_frames(normal)
    np.testing.assert_allclose(frames, law.contact_frames(normal), rtol=0.0, atol=1e-15)
    B = rng.standard_normal((40 * d, 40 * d))
    W = B @ B.T
    W.setflags(write=False)
    np.testing.assert_allclose(
        kernels.local_delassus(W, frames),
        law.local_delassus(W, frames),
        rtol=0.0,
        atol=1e-13 * np.abs(W).max(),
    )


@pytest.mark.parametrize(("d", "twice"), CASES)
def test_statuses_residual_and_projection_kernels_are_their_numpy_twins(d: int, twice: int) -> None:
    """The same statuses (every one met), residuals to round-off, the same projection."""
    rng = np.random.default_rng(80 + 10 * d + twice)
    seen = np.zeros(3, int)
    for _ in range(5):
        local = random_problem(rng, d, 24, twice)
        p, y = random_state(rng, local)
        arguments = law_arguments(local, p, y)
        status = kernels.statuses(*arguments)
        np.testing.assert_array_equal(status, law.statuses(*arguments))
        seen += np.bincount(status, minlength=3)
        np.testing.assert_allclose(
            kernels.residual(*arguments), law.residual(*arguments), rtol=1e-14, atol=1e-300
        )
        compiled, plain = p.copy(), p.copy()
        assert kernels.project(compiled, local.mu) == law.project(plain, local.mu)
        np.testing.assert_allclose(compiled, plain, rtol=1e-15, atol=0.0)
    assert (seen >= 10).all(), seen


@pytest.mark.parametrize(("d", "twice"), CASES)
@pytest.mark.parametrize("redundant", [False, True])
def test_newton_system_and_update_kernels_are_their_numpy_twins(
    d: int, twice: int, redundant: bool
) -> None:
    """The same unknowns and keys, the matrix and right-hand side to round-off, the same
    slopes and symmetry, with separated contacts that carry a force and sliding ones (3D:
    with the bending term; 2D: eliminated unless redundant); then the same new forces,
    velocities, projections and largest residual from a random step."""
    rng = np.random.default_rng(90 + 10 * d + twice + redundant)
    for _ in range(5):
        local = random_problem(rng, d, 24, twice)
        p, y = random_state(rng, local)
        status = law.statuses(*law_arguments(local, p, y))
        assert (status == law.SLIDING).any() and (status == law.SEPARATED).any()
        arguments = (local.Wl, y, local.rate, local.mu, local.wnn, local.alpha, p, status)
        compiled = kernels.newton_system(*arguments, redundant)
        A, rhs, columns, key, slope, symmetric = law.newton_system(*arguments, redundant)
        assert A.shape == (columns.size, columns.size) and rhs.shape == columns.shape
        np.testing.assert_array_equal(compiled[2], columns)
        np.testing.assert_array_equal(compiled[3], key)
        np.testing.assert_allclose(compiled[0], A, rtol=0.0, atol=1e-14 * np.abs(A).max())
        np.testing.assert_allclose(compiled[1], rhs, rtol=0.0, atol=1e-14 * np.abs(rhs).max())
        np.testing.assert_array_equal(compiled[4], slope)
        assert not symmetric and compiled[5] == symmetric
        eliminated = d == 2 and not redundant
        assert slope.any() == (eliminated and local.mu[status == law.SLIDING].any())
        assert (columns.size < (status != law.SEPARATED).sum() * d) == eliminated
        step = rng.standard_normal(columns.size)
        update = (local.Wl, local.y0, local.rate, local.mu, local.wnn, local.alpha, p, step)
        compiled = kernels.newton_update(*update, columns, slope)
        plain = law.newton_update(*update, columns, slope)
        for got, expected in zip(compiled, plain, strict=True):
            np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize(("d", "twice"), CASES)
def test_compiled_pgs_sweep_is_its_python_source_to_round_off(d: int, twice: int) -> None:
    """`pgs_sweep` (numba) and `pgs_sweep_python` (its source run by Python) give the same
    forces and velocities to round-off over ten sweeps on random problems, from random
    starts, whose contacts end separated, sticking and sliding."""
    rng = np.random.default_rng(60 + 10 * d + twice)
    seen = np.zeros(3, int)
    for _ in range(4):
        local = random_problem(rng, d, 24, twice)
        constants = delassus.sweep_constants(local.Wl, d, local.floor)
        WlT = np.ascontiguousarray(local.Wl.T)
        start = rng.standard_normal((24, d))
        compiled, plain = start.copy(), start.copy()
        compiled_y, plain_y = local.velocity(start), local.velocity(start)
        arguments = (WlT, local.rate, local.mu, local.wnn, constants)
        for _ in range(10):
            kernels.pgs_sweep(*arguments, compiled, compiled_y)
            kernels.pgs_sweep_python(*arguments, plain, plain_y)
        size, speed = np.abs(plain).max(), np.abs(plain_y).max()
        np.testing.assert_allclose(compiled, plain, rtol=0.0, atol=1e-12 * size)
        np.testing.assert_allclose(compiled_y, plain_y, rtol=0.0, atol=1e-12 * speed)
        np.testing.assert_allclose(plain_y, local.velocity(plain), atol=1e-12 * speed)
        tangential = np.linalg.norm(plain[:, 1:], axis=1)
        edge = np.isclose(tangential, local.mu * plain[:, 0], rtol=1e-9) & (plain[:, 0] > 0)
        seen += [(plain[:, 0] == 0).sum(), edge.sum(), (~edge & (plain[:, 0] > 0)).sum()]
    assert (seen >= 4).all(), seen  # separated, sliding and sticking contacts, several times


@pytest.mark.parametrize(("d", "twice"), CASES)
def test_newton_steps_on_the_numpy_twins_are_those_on_the_kernels(d: int, twice: int) -> None:
    """A Newton step solved on the numpy Newton system (np.linalg.solve, or lstsq when a node
    has several contacts) is the solver's step (on the kernel's) to round-off."""
    rng = np.random.default_rng(100 + 10 * d + twice)
    local = random_problem(rng, d, 24, twice)
    p, y = random_state(rng, local)
    status = law.statuses(*law_arguments(local, p, y))
    A, rhs, columns, _, slope, _ = law.newton_system(
        local.Wl, y, local.rate, local.mu, local.wnn, local.alpha, p, status, local.redundant
    )
    solve = np.linalg.lstsq(A, rhs, rcond=1e-12)[0] if local.redundant else np.linalg.solve(A, rhs)
    expected = law.newton_update(
        local.Wl, local.y0, local.rate, local.mu, local.wnn, local.alpha, p, solve, columns, slope
    )[0]
    new = local.newton_step(p, y)
    np.testing.assert_allclose(new, expected, rtol=0.0, atol=1e-10 * np.abs(expected).max())
