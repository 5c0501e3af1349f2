"""The response rows of one factorization (softmj.core.integrators.responses) against a dense
inverse of the same matrix: R = h theta S_ff^{-1} on the free DOFs, zero on the fixed."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from softmj.core.integrators import responses as module
from softmj.core.integrators.responses import Responses
from softmj.core.linsolve import Factorization

N_DOFS, HTH = 40, 2e-3


@pytest.fixture()
def case() -> tuple[Responses, np.ndarray, np.ndarray]:
    """Responses of a random sparse SPD matrix with 6 fixed DOFs, and the dense R."""
    rng = np.random.default_rng(7)
    B = sp.random(N_DOFS, N_DOFS, density=0.1, random_state=rng)
    S = (B @ B.T + N_DOFS * sp.eye(N_DOFS)).tocsr()
    fixed = np.array([0, 5, 9, 17, 30, 39])
    free = np.setdiff1d(np.arange(N_DOFS), fixed)
    S_ff = S[free][:, free]
    R = np.zeros((N_DOFS, N_DOFS))
    R[np.ix_(free, free)] = HTH * np.linalg.inv(S_ff.toarray())
    return Responses(Factorization(S_ff, "test matrix"), free, N_DOFS, HTH), R, fixed


def test_rows_columns_and_blocks_are_those_of_the_inverse(case) -> None:
    responses, R, fixed = case
    dofs = np.array([3, 5, 12, 3, 22])  # a repeat and a fixed DOF
    assert responses.missing(dofs) == 5
    np.testing.assert_allclose(responses.rows(dofs), R[dofs], rtol=0, atol=1e-12 * np.abs(R).max())
    assert responses.missing(dofs) == 0 and responses.missing(np.array([3, 4])) == 1
    np.testing.assert_allclose(responses.columns(dofs), R[:, dofs], atol=1e-12 * np.abs(R).max())
    assert np.all(responses.rows(fixed) == 0.0)
    block = responses.delassus(dofs)
    np.testing.assert_allclose(block, R[np.ix_(dofs, dofs)], atol=1e-12 * np.abs(R).max())
    assert not block.flags.writeable and block.flags.c_contiguous
    assert responses.delassus(dofs.copy()) is block  # kept for the same DOFs
    assert responses.delassus(dofs[:3]).shape == (3, 3)


@pytest.mark.parametrize("limit", [2**62, 0])  # always the rows, always a back-substitution
def test_a_force_adds_its_response_by_rows_or_by_a_solve(case, monkeypatch, limit) -> None:
    responses, R, _ = case
    monkeypatch.setattr(module, "ROWS_COMBINED_UP_TO", limit)
    force = np.zeros(N_DOFS)
    force[[1, 5, 8, 20, 21, 33]] = np.random.default_rng(3).standard_normal(6)
    w = np.linspace(-1.0, 1.0, N_DOFS)
    expected = w + R @ force
    responses.add_to(w, force)
    np.testing.assert_allclose(w, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert responses.missing(np.flatnonzero(force)) == (0 if limit else 6)
