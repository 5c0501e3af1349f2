"""The exact exponential reference against an independent method, and what it shows.

The exponential integrator and scipy's Radau share only the right-hand side of the lecture's
first-order system; one is exact for piecewise-linear inputs, the other adaptive. Their
agreement checks both. (Convergence orders of the other integrators are in
test_integrators.py, on smooth problems: the lecture's kinks excite modes no practical dt
resolves, so its mid-push error is not in the asymptotic range.)
"""

from __future__ import annotations

import numpy as np

from softmj import Body, Simulation, StandardLinearSolid, lecture, rectangle
from softmj.core.integrators import Reference


def dent_history(integrator, dt: float, until: float, nodes: int = 4) -> np.ndarray:
    scene = lecture.build(nodes=nodes, integrator=integrator, dt=dt)
    records = scene.simulation.run(until=until)
    return np.array([lecture.mean_pushed_displacement(scene, u) for u in records.array("u")])


def small_push(integrator) -> np.ndarray:
    """A 3x3-node SLS square pushed at one top node for 0.05 s, held, released at 0.1 s; the
    displacement field at the end of each constraint stretch (0.1 s and 0.2 s)."""
    mesh = rectangle(0.02, 0.02, 3, 3)
    body = Body(
        mesh=mesh, material=StandardLinearSolid(2e4, 4e4, 40.0, 0.3), density=1000.0, thickness=0.01
    )
    sim = Simulation(body, dt=1e-3, integrator=integrator, alpha=1e3)
    sim.fix("base", [0, 1, 2])
    sim.prescribe(
        "poke", [7], ([0.0, 0.05, 0.1], [[0.0, 0.0], [0.0, -2e-3], [0.0, -2e-3]]), end=0.1
    )
    ends = []
    for until in (0.1, 0.2):
        sim.run(until=until, record=())
        ends.append(sim.state.u.copy())
    return np.array(ends)


def test_exponential_matches_radau():
    """Exact vs Radau (its default rtol 1e-8, atol 1e-12) at the ends of the solver's
    integration stretches (Radau's own step ends there, so its order-3 dense output plays no
    part): within 1e-10 of the 2 mm push (measured 2e-13 of it; rtol 1e-9: 6e-15, in 2.4x the
    CPU time)."""
    exact = small_push("exponential")
    radau = small_push(Reference("Radau"))
    assert np.max(np.abs(exact - radau)) < 1e-10 * 2e-3


def test_exponential_does_not_depend_on_its_step():
    """Exact stepping: dt and dt/2 land on the same states (kinks on both grids)."""
    coarse = dent_history("exponential", 1e-3, 2.2)
    fine = dent_history("exponential", 5e-4, 2.2)[::2]
    assert np.max(np.abs(coarse - fine)) < 1e-12


def test_exponential_is_exact_on_the_prescribed_path():
    """During the push the pushed nodes follow b(t) up to the Baumgarte error (alpha=1e6)."""
    history = dent_history("exponential", 1e-3, 1.0)
    path = -lecture.PUSH_DEPTH * np.linspace(0.0, 1.0, len(history))
    assert np.max(np.abs(history - path)) < 1e-9 * lecture.PUSH_DEPTH
