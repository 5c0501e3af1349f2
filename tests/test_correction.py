"""Constraints held on a kept factorization by a correction, against factoring each set.

The correction (softmj.core.integrators.correction) solves the same linear equations as
eliminating the new constrained DOFs, so a run whose integrator factors every new set
(`Implicit(corrections=False)`, the independent computation) must give the same states and
multipliers to round-off, with fewer factorizations. Cases: a clamp of a few top nodes of a
3D box that starts and ends (its rows are solved for it), the same with the energy account
(the balance must stay closed), and a clamp of nodes that rest on a plane (their rows are the
contact solve's already: the whole bottom is held without a new factorization).
"""

from __future__ import annotations

import numpy as np
import pytest

from softmj import Body, Maxwell, Simulation, box
from softmj.core.integrators import Implicit
from softmj.core.integrators.correction import row_budget
from softmj.core.obstacles import ObstacleContact, StaticObstacle

G = 9.81
MESH = box((0.04, 0.04, 0.04), (6, 6, 6))
BODY = Body(mesh=MESH, material=Maxwell(E=5e4, c=5e3, nu=0.45), density=1000.0)
BOTTOM = MESH.nodes_where(lambda p: p[:, 2] < 1e-9)
TOP = MESH.nodes_where(lambda p: p[:, 2] > 0.04 - 1e-9)
#: Round-off between the two ways of solving the same equations, relative to max |u|.
ROUND_OFF = 1e-9


def clamped_run(corrections: bool, *, energy: bool = False) -> tuple[Simulation, list]:
    """A box sagging under gravity with its base fixed; three top nodes are clamped from
    5 ms to 15 ms (20 steps of 1 ms). Returns the simulation and the states."""
    sim = Simulation(
        BODY,
        dt=1e-3,
        integrator=Implicit(corrections=corrections),
        gravity=(0, 0, -G),
        energy=energy,
    )
    sim.fix("base", BOTTOM)
    sim.fix("clamp", TOP[:3], start=0.005, end=0.015)
    states = []
    for _ in range(20):
        states.append(sim.step())
    return sim, states


def largest_gap(a: list, b: list, field: str) -> float:
    """max |a - b| over the run, relative to max |b|, for a state field."""
    x = np.array([getattr(s, field) for s in a])
    y = np.array([getattr(s, field) for s in b])
    return float(np.abs(x - y).max() / np.abs(y).max())


def test_a_clamp_of_a_few_nodes_is_held_on_the_kept_factorization() -> None:
    """9 clamped DOFs, within the row budget of the 540 free DOFs: one factorization for
    the whole run (the set after the clamp is the one before it), against two when every
    set is factored; the same u, v and clamp forces to round-off."""
    assert 9 <= row_budget(540, 3)
    corrected_sim, corrected = clamped_run(True)
    factored_sim, factored = clamped_run(False)
    assert (corrected_sim.integrator.factorizations, factored_sim.integrator.factorizations) == (
        1,
        2,
    )
    assert largest_gap(corrected, factored, "u") < ROUND_OFF
    assert largest_gap(corrected, factored, "v") < ROUND_OFF
    clamp = [s for s in factored if "clamp" in s.multipliers]
    held = [s for s in corrected if "clamp" in s.multipliers]
    assert len(clamp) == len(held) == 10
    forces = np.array([s.multipliers["clamp"] for s in held])
    reference = np.array([s.multipliers["clamp"] for s in clamp])
    assert np.abs(forces - reference).max() < ROUND_OFF * np.abs(reference).max()
    base = np.array([s.multipliers["base"] for s in corrected])
    base_reference = np.array([s.multipliers["base"] for s in factored])
    assert np.abs(base - base_reference).max() < ROUND_OFF * np.abs(base_reference).max()


def test_the_energy_account_stays_closed_with_a_correction() -> None:
    """The clamp's work is counted with the other constraints': the balance (stored +
    kinetic + dissipated + numerical - work) stays at round-off of the energies."""
    sim, _ = clamped_run(True, energy=True)
    totals = sim.account.totals()
    scale = max(abs(v) for v in totals.values() if isinstance(v, float))
    assert abs(totals["balance"]) < 1e-9 * scale


@pytest.mark.slow
def test_nodes_resting_in_contact_are_held_without_a_new_factorization() -> None:
    """A free box settles on a frictional plane; then its whole bottom (36 nodes, 108 DOFs,
    far past the row budget for new rows) is clamped. Every bottom DOF already has its row
    (the contact solve asked for it), so the clamp is a correction: one factorization in
    all, the same states as factoring the clamped set, to round-off, and, as there, no
    contact force once every contact is on a held DOF."""

    def run(corrections: bool) -> tuple[Simulation, list]:
        sim = Simulation(
            BODY, dt=1e-3, integrator=Implicit(corrections=corrections), gravity=(0, 0, -G)
        )
        sim.fix("clamp", BOTTOM, start=0.03)
        contact = ObstacleContact(BODY, [StaticObstacle(kind="plane", friction=1.0)], 1e-3)
        states, contact_forces = [], []
        for _ in range(40):
            sim.state, _ = sim.integrator.step(sim.problem, sim.state, sim.dt, contact=contact)
            states.append(sim.state)
            contact_forces.append(np.abs(contact.last.force).max())
        return sim, states, contact_forces

    assert 3 * BOTTOM.size > row_budget(BODY.n_dofs, 3)
    corrected_sim, corrected, corrected_contact = run(True)
    factored_sim, factored, factored_contact = run(False)
    # the plane carries the box until the clamp; then the clamp does, and contacts on held
    # DOFs get no force (eliminated, their compliance is exactly zero; corrected too)
    weight = BODY.total_mass() * G
    assert min(corrected_contact[20:30]) > 0.01 * weight / BOTTOM.size
    assert max(factored_contact[30:]) == 0.0
    assert max(corrected_contact[30:]) == 0.0
    assert corrected_sim.integrator.factorizations == 1
    assert factored_sim.integrator.factorizations == 2
    assert largest_gap(corrected, factored, "u") < ROUND_OFF
    assert largest_gap(corrected, factored, "v") < ROUND_OFF
