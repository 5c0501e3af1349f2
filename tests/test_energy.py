"""The energy account closes, dissipation is never negative, and prescribed nodes stay on path.

Every run here is checked two ways: the account's own balance

    work = (kinetic + stored) - initial + dissipated + numerical   (to <= 1e-6 of the work)

and the account's terms against quantities computed here from the states alone (kinetic and
stored energy from u, v, zeta and the body's matrices; the work of constraints from the
multipliers; the work of gravity and loads from the nodal forces), so a term the integrator
forgot to report cannot hide inside the balance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from softmj import (
    Body,
    Elastic,
    GeneralizedMaxwell,
    KelvinVoigt,
    Simulation,
    StandardLinearSolid,
    State,
    ThreeElement,
    rectangle,
)
from softmj.core.integrators import Implicit

#: The account must close to this fraction of the work done (the brief's promise).
BALANCE_RTOL = 1e-6
#: Independent recomputations of a term agree with the account to this relative tolerance.
TERM_RTOL = 1e-9

# The lecture sample (SI): 0.3 m square, 1 cm thick, pushed 8 cm over 1 s, held 1 s, released.
SIZE, THICKNESS, DENSITY = 0.3, 0.01, 1000.0
PUSH = 0.08
T_RELEASE = 2.0
#: The lecture runs to 7 s; 4 s (2 s after the release) keeps this file fast.
LECTURE_END = 4.0
LECTURE = ThreeElement(E=1e6, c1=40.0, c2=2e6, nu=0.48)
PUSHED = {10: np.arange(93, 97), 4: np.array([13, 14])}
PATH_TIMES = np.array([0.0, 1.0, 2.0])
PATH_VALUES = np.array([[0.0, 0.0], [0.0, -PUSH], [0.0, -PUSH]])

INTEGRATORS = ["implicit", "trapezoid"]


def middle_strip(mesh):
    """Region 1 for triangles whose centroid lies in the middle third of the height."""
    centroid_y = mesh.points[mesh.cells].mean(axis=1)[:, 1]
    return mesh.with_regions(((centroid_y > SIZE / 3) & (centroid_y < 2 * SIZE / 3)).astype(int))


def lecture_sim(material, integrator, n=10, dt=2e-3, layered=False) -> Simulation:
    mesh = rectangle(SIZE, SIZE, n, n)
    if layered:
        mesh = middle_strip(mesh)
    body = Body(mesh=mesh, material=material, density=DENSITY, thickness=THICKNESS)
    sim = Simulation(body, dt=dt, integrator=integrator, energy=True)
    sim.fix("base", np.arange(n))
    sim.prescribe("push", PUSHED[n], (PATH_TIMES, PATH_VALUES), end=T_RELEASE)
    return sim


@dataclass
class Ledger:
    """Per-step checks collected by `observe` while a simulation runs."""

    sim: Simulation
    previous: State
    t: list[float] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    balance: list[float] = field(default_factory=list)
    dissipation_increments: list[float] = field(default_factory=list)
    numerical_increments: list[float] = field(default_factory=list)
    kinetic_mismatch: float = 0.0
    stored_mismatch: float = 0.0
    work_constraints: float = 0.0
    work_gravity: float = 0.0
    _dissipated: dict[str, float] = field(default_factory=dict)
    _numerical: float = 0.0

    def __post_init__(self) -> None:
        body = self.sim.body
        self.M = body.mass_matrix()
        self.K = body.matrix(body.spring_data)
        self.K_modes = [body.matrix(d) for d in body.mode_data]
        self.gravity = self.sim.problem.gravity_force()

    def __call__(self, state: State) -> None:
        sim, account = self.sim, self.sim.account
        du = state.u - self.previous.u
        self.t.append(state.t)
        self.u.append(state.u.copy())
        self.balance.append(account.balance_error())
        # Every dashpot and every mode dissipates >= 0 in every step.
        for key, total in account.dissipated.items():
            self.dissipation_increments.append(total - self._dissipated.get(key, 0.0))
        self._dissipated = dict(account.dissipated)
        numerical = sum(account.numerical.values())
        self.numerical_increments.append(numerical - self._numerical)
        self._numerical = numerical
        # Kinetic and stored energy recomputed from the state.
        kinetic = 0.5 * state.v @ (self.M @ state.v)
        stored = 0.5 * state.u @ (self.K @ state.u) + sum(
            0.5 * z @ (K_m @ z) for K_m, z in zip(self.K_modes, state.zeta, strict=True)
        )
        scale = max(abs(kinetic) + abs(stored), 1e-300)
        self.kinetic_mismatch = max(self.kinetic_mismatch, abs(kinetic - account.kinetic) / scale)
        stored_account = sum(account.stored.values())
        self.stored_mismatch = max(self.stored_mismatch, abs(stored - stored_account) / scale)
        # Work of the constraint forces from the multipliers (force on the body [N]).
        constraints = sim.problem.constraints.constraints
        for name, force in state.multipliers.items():
            self.work_constraints += float(du[constraints[name].dofs(sim.body.dim)] @ force)
        self.work_gravity += float(du @ self.gravity)
        self.previous = state


def run(sim: Simulation, until: float):
    ledger = Ledger(sim, sim.state)
    records = sim.run(until, observe=ledger)
    return ledger, records


def assert_closes(ledger: Ledger, records) -> dict[str, float]:
    totals = ledger.sim.account.totals()
    assert max(ledger.balance) <= BALANCE_RTOL, f"worst balance error {max(ledger.balance):.3g}"
    assert ledger.sim.account.balance_error() <= BALANCE_RTOL
    # Nothing negative hides in the dissipation, step by step and term by term.
    scale = max(abs(totals["work"]), totals["dissipated"], 1e-300)
    worst = min(ledger.dissipation_increments, default=0.0)
    assert worst >= -1e-14 * scale, f"a dashpot or mode dissipated {worst:.3g} J in one step"
    dissipated = np.array([e["dissipated"] for e in records.energy])
    assert np.all(np.diff(dissipated) >= -1e-14 * scale)
    # The account's terms against independent recomputations.
    assert ledger.kinetic_mismatch <= TERM_RTOL
    assert ledger.stored_mismatch <= TERM_RTOL
    work_scale = max(abs(totals["work"]), 1e-300)
    assert abs(ledger.work_constraints - totals["work_constraints"]) <= TERM_RTOL * work_scale
    assert abs(ledger.work_gravity - totals["work_gravity"]) <= TERM_RTOL * work_scale
    assert totals["work"] > 0.0
    return totals


# The lecture push, run once per integrator and shared by the tests below -------------------


@pytest.fixture(scope="module", params=INTEGRATORS)
def lecture_push(request):
    sim = lecture_sim(LECTURE, request.param)
    ledger, records = run(sim, LECTURE_END)
    return request.param, ledger, records


def test_lecture_push_energy_closes(lecture_push):
    integrator, ledger, records = lecture_push
    totals = assert_closes(ledger, records)
    # The push does about 34 J of work; 2 s after the release nearly all of it is spent.
    assert 30.0 < totals["work_constraints"] < 40.0
    assert totals["kinetic"] + totals["stored"] < 1e-2 * totals["work"]
    if integrator == "trapezoid":
        assert totals["numerical"] == 0.0
        assert all(d == 0.0 for d in ledger.numerical_increments)
    else:
        assert totals["numerical"] > 0.0


def test_prescribed_nodes_follow_their_path(lecture_push):
    _, ledger, _ = lecture_push
    sim = ledger.sim
    pushed = PUSHED[10]
    t = np.array(ledger.t)
    u = np.array(ledger.u).reshape(len(t), -1, 2)
    held = t <= T_RELEASE + 1e-9
    assert held.sum() == round(T_RELEASE / sim.dt)
    path_y = np.interp(t[held], PATH_TIMES, PATH_VALUES[:, 1])
    error_y = np.abs(u[held][:, pushed, 1] - path_y[:, None]).max()
    error_x = np.abs(u[held][:, pushed, 0]).max()
    assert max(error_x, error_y) <= 1e-9 * PUSH, (error_x, error_y)
    assert np.abs(u[:, :10]).max() <= 1e-9 * PUSH  # the base stays put throughout
    # After the release the pushed nodes spring back part of the way.
    assert u[-1][pushed, 1].mean() > -0.9 * PUSH


# Other bodies and loadings ---------------------------------------------------------------


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_kelvin_voigt_free_vibration_under_gravity_closes(integrator):
    mesh = rectangle(SIZE, SIZE, 6, 6)
    body = Body(mesh=mesh, material=KelvinVoigt(1e6, 50.0, 0.48), density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=1e-3, integrator=integrator, gravity=(0.0, -9.81), energy=True)
    sim.fix("base", np.arange(6))
    ledger, records = run(sim, 0.5)
    totals = assert_closes(ledger, records)
    assert totals["work_gravity"] > 0.0 and totals["work_constraints"] == 0.0


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_nodal_loads_energy_closes(integrator):
    mesh = rectangle(SIZE, SIZE, 6, 6)
    body = Body(
        mesh=mesh,
        material=StandardLinearSolid(5e5, 5e5, 1e5, 0.45),
        density=DENSITY,
        thickness=0.01,
    )
    sim = Simulation(body, dt=1e-3, integrator=integrator, energy=True)
    sim.fix("base", np.arange(6))

    def shaking(t: float) -> np.ndarray:
        return np.array([[5.0 * np.sin(20.0 * t), -3.0]])

    constant = np.array([[1.0, 2.0]])
    sim.add_load("shake", [30, 31], shaking)
    sim.add_load("corner", [35], constant)
    theta = 1.0 if integrator == "implicit" else 0.5
    work_loads = 0.0

    def nodal(t: float) -> np.ndarray:
        f = np.zeros((36, 2))
        f[[30, 31]] += shaking(t)
        f[35] += constant[0]
        return f.ravel()

    ledger = Ledger(sim, sim.state)

    def observe(state: State) -> None:
        nonlocal work_loads
        du = state.u - ledger.previous.u
        t0 = ledger.previous.t
        work_loads += du @ (theta * nodal(state.t) + (1 - theta) * nodal(t0))
        ledger(state)

    records = sim.run(0.5, observe=observe)
    totals = assert_closes(ledger, records)
    assert abs(work_loads - totals["work_external"]) <= TERM_RTOL * abs(totals["work"])


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_generalized_maxwell_energy_closes(integrator):
    mesh = rectangle(SIZE, SIZE, 6, 6)
    material = GeneralizedMaxwell(2e5, [(5e5, 0.01), (3e5, 0.1), (1e5, 1.0)], 0.45)
    body = Body(mesh=mesh, material=material, density=DENSITY, thickness=0.01)
    assert body.n_modes == 3
    sim = Simulation(body, dt=2e-3, integrator=integrator, energy=True)
    sim.fix("base", np.arange(6))
    sim.prescribe("push", [33, 34], ([0.0, 0.2, 0.4], [[0, 0], [0, -0.03], [0, -0.03]]), end=0.4)
    ledger, records = run(sim, 0.6)
    totals = assert_closes(ledger, records)
    # Three Maxwell modes, each dissipating on its own account in both Lamé channels.
    assert sum(1 for key in sim.account.dissipated if "MaxwellBranch" in key) == 3 * 2
    assert totals["dissipated"] > 0.5 * totals["work"]


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_layered_body_energy_closes(integrator):
    soft = ThreeElement(E=0.2e6, c1=40.0, c2=2e6, nu=0.48)
    sim = lecture_sim({0: LECTURE, 1: soft}, integrator, n=4, dt=2e-3, layered=True)
    assert sim.body.n_modes == 2  # the soft strip relaxes 5 times slower
    ledger, records = run(sim, 3.0)
    assert_closes(ledger, records)


# Numerical dissipation of the theta-method on an elastic body ------------------------------


def elastic_free_vibration(theta: float, steps: int = 400):
    """A clamped elastic square kicked by a load pulse, then left alone."""
    mesh = rectangle(SIZE, SIZE, 5, 5)
    body = Body(mesh=mesh, material=Elastic(1e6, 0.3), density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=1e-3, integrator=Implicit(theta=theta), energy=True)
    sim.fix("base", np.arange(5))
    sim.add_load("kick", [22], lambda t: [[2.0, -5.0]] if t < 0.02 else [[0.0, 0.0]])
    M, K = body.mass_matrix(), body.matrix(body.spring_data)
    states, numerical = [sim.state], [0.0]

    def observe(state: State) -> None:
        states.append(state)
        numerical.append(sum(sim.account.numerical.values()))

    sim.run(steps * sim.dt, observe=observe)
    return sim, states, np.diff(numerical), M, K


@pytest.mark.parametrize("theta", [0.5, 0.75, 1.0])
def test_numerical_dissipation_is_the_closed_form(theta):
    """(theta - 1/2) (|dv|_M^2 + |du|_K^2) per step: zero for trapezoid, > 0 otherwise."""
    sim, states, increments, M, K = elastic_free_vibration(theta)
    expected = np.array(
        [
            (theta - 0.5) * ((b.v - a.v) @ (M @ (b.v - a.v)) + (b.u - a.u) @ (K @ (b.u - a.u)))
            for a, b in zip(states[:-1], states[1:], strict=True)
        ]
    )
    assert sim.account.balance_error() <= BALANCE_RTOL
    assert sum(sim.account.dissipated.values()) == 0.0  # no dashpot, no mode
    if theta == 0.5:
        assert np.all(increments == 0.0)
    else:
        assert np.all(increments >= 0.0) and increments.sum() > 0.0
    np.testing.assert_allclose(increments, expected, rtol=1e-9, atol=1e-15 * expected.max())


def test_trapezoid_conserves_elastic_energy_after_the_kick():
    sim, states, _, M, K = elastic_free_vibration(0.5)
    free = [s for s in states if s.t > 0.02 + 1e-9]
    energy = np.array([0.5 * s.v @ (M @ s.v) + 0.5 * s.u @ (K @ s.u) for s in free])
    assert energy[0] > 0.0
    assert np.ptp(energy) <= 1e-11 * energy[0], np.ptp(energy) / energy[0]


def test_backward_euler_energy_decays_after_the_kick():
    sim, states, increments, M, K = elastic_free_vibration(1.0)
    free = [s for s in states if s.t > 0.02 + 1e-9]
    energy = np.array([0.5 * s.v @ (M @ s.v) + 0.5 * s.u @ (K @ s.u) for s in free])
    assert np.all(np.diff(energy) <= 1e-14 * energy[0])
    # What the elastic energy lost is exactly what the account calls numerical dissipation.
    lost = energy[0] - energy[-1]
    numerical_after = increments[len(states) - len(free) :].sum()
    assert lost > 0.0
    assert abs(lost - numerical_after) <= 1e-9 * energy[0]
