"""Contacts of corotational bodies: the responses the contact solve sees and the forces a
coupled step keeps.

Expected values: the inverse of a matrix turned blockwise by a rotation P is the inverse
turned alike, (P S P^T)^-1 = P S^-1 P^T (P orthogonal), computed here with numpy's dense
inverse. Signorini's and Coulomb's conditions on the velocities a step ended with are checked
in tests/test_contact_check.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from softmj.core import meshgen
from softmj.core.body import Body
from softmj.core.integrators import Implicit, corotational
from softmj.core.integrators.corotational import TurnedResponses, TurningSystem
from softmj.core.rheology import Elastic
from softmj.coupling import CoSimulation, ScenarioRunner, SoftBodySpec
from softmj.demos.grasp_lift_3d import (
    DENSITY,
    LIFT,
    NU,
    SQUEEZE,
    E,
    build,
    scenario,
    soft_mesh,
)
from softmj.resources import model_path


def rotation_about(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rodrigues' rotation by `angle` [rad] about `axis`."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross


def test_turned_responses_are_those_of_the_matrix_turned_since_the_factor_was_made():
    # a kept factor made when the body's mean rotation was Q1, asked for at Q2: its
    # responses are those of its matrix turned by Q2 Q1^T (not by Q2)
    body = Body(mesh=meshgen.box((0.02,) * 3, (3,) * 3), material=Elastic(1e5, 0.3), density=1e3)
    hth, n = 1e-3, body.n_dofs
    mass = body.mass_matrix()
    S = (mass + hth * hth * sum(body.term_matrices)).tocsr()  # M + h^2 K, SPD
    system = TurningSystem(np.arange(n), n, hth, "test body", mass)
    Q1, Q2 = rotation_about((1, 0, 0), 0.5 * np.pi), rotation_about((1, 1, 0), 0.3)
    system.solve(S, np.ones(n), np.zeros(n), Q1)  # makes the factor, at mean rotation Q1
    responses = TurnedResponses(system.responses(), system.turn_since(Q2), 3)
    P = np.kron(np.eye(n // 3), Q2 @ Q1.T)
    expected = hth * P @ np.linalg.inv(S.toarray()) @ P.T
    dofs = np.array([0, 1, 2, 30, 31, 32, n - 3, n - 2, n - 1])  # whole nodes
    assert responses.delassus(dofs) == pytest.approx(expected[np.ix_(dofs, dofs)], rel=1e-9)
    force = np.zeros(n)
    force[[3, 4, 5]] = [0.1, -0.2, 0.3]
    assert responses.apply(force) == pytest.approx(expected @ force, rel=1e-9, abs=1e-15)


def test_a_coupled_corotational_step_keeps_the_forces_of_its_last_contact_solve():
    # a corotational step solves its contacts again until their velocities match the
    # step's own response; the forces the body was stepped with, and MuJoCo gets, are those
    # of the last solve, not of the first (on the kept factor's approximate responses)
    cosim = build(
        "three_element", 1e-3, 4, "cube", model="gripper_wrist.xml", kinematics="corotational"
    )
    soft = cosim.soft("cube")
    solve, solved = soft.solver.solve, []

    def recording(*args):
        solved.append(solve(*args))
        return solved[-1]

    soft.solver.solve = recording
    kept, repeated = [], []

    def observe(_) -> None:
        if solved:
            kept.append(np.array_equal(soft.last_forces, solved[-1].forces))
            repeated.append(
                len(solved) > 1
                and not np.allclose(solved[0].forces, solved[-1].forces, rtol=1e-12, atol=0.0)
            )
        solved.clear()

    phases = scenario(SQUEEZE, LIFT, 0.05, 0.2)[:3]  # settle, descend, squeeze
    ScenarioRunner(cosim, phases).run(observe=observe)
    assert len(kept) > 100 and all(kept)
    assert any(repeated)  # steps whose first solve was not the last


def squeezed(monkeypatch: pytest.MonkeyPatch, refactor_matches: int) -> tuple[np.ndarray, int]:
    """The short grasp's settle, descend and squeeze of a 4 x 4 x 4-node corotational cube
    with the kept factor made again after this many unmatched contact solves: the cube's
    final displacement and the factors its steps made."""
    monkeypatch.setattr(corotational, "REFACTOR_MATCHES", refactor_matches)
    cosim = build(
        "three_element", 1e-3, 4, "cube", model="gripper_wrist.xml", kinematics="corotational"
    )
    ScenarioRunner(cosim, scenario(SQUEEZE, LIFT, 0.05, 0.2)[:3]).run()
    soft = cosim.soft("cube")
    return soft.state.u.copy(), soft.sim.integrator.factorizations


def test_a_match_on_a_factor_made_again_lands_where_the_kept_one_does(monkeypatch):
    # both find the forces whose velocities are the step's own (to MATCH_RTOL), each within
    # the contact solve's rtol (1e-6 of its velocity scale): the same motion to 1e-5
    kept, kept_factors = squeezed(monkeypatch, corotational.MAX_MATCHES + 1)
    remade, remade_factors = squeezed(monkeypatch, 1)
    assert remade_factors > kept_factors + 10  # the refactoring path ran
    assert remade == pytest.approx(kept, rel=0, abs=1e-5 * np.abs(kept).max())


def test_newton_steps_make_their_kept_factor_again_of_their_own_tangent(monkeypatch):
    # Newton iterations make no first-sweep matrix: a step whose contacts are not matched
    # after REFACTOR_MATCHES solves makes its factor of the symmetric part of its tangent
    # (it failed with an AttributeError before); the squeeze then lands where the run on the
    # kept factor does, within the contact solve's rtol (as the lagged test above)
    def run(refactor_matches: int) -> tuple[np.ndarray, int]:
        monkeypatch.setattr(corotational, "REFACTOR_MATCHES", refactor_matches)
        cube = Body(
            mesh=soft_mesh("cube", 3),
            material=Elastic(E, NU),
            density=DENSITY,
            kinematics="corotational",
            name="cube",
        )
        cosim = CoSimulation(
            model_path("gripper_wrist.xml"),
            [SoftBodySpec(name="cube", body=cube)],
            dt=1e-3,
            integrator=Implicit(rotations="newton"),
            contact_options={"rtol": 1e-6},
            record=False,
        )
        ScenarioRunner(cosim, scenario(SQUEEZE, LIFT, 0.05, 0.2)[:3]).run()
        soft = cosim.soft("cube")
        return soft.state.u.copy(), soft.sim.integrator.factorizations

    kept, kept_factors = run(corotational.MAX_MATCHES + 1)
    remade, remade_factors = run(1)
    assert remade_factors > kept_factors + 10  # the refactoring path ran
    assert remade == pytest.approx(kept, rel=0, abs=1e-5 * np.abs(kept).max())
