"""Hard cases stay stable and finite under the implicit integrator; divergence is reported.

Each case pushes or kicks a small clamped square and checks that the state stays finite and
bounded and that, once nothing does work on the body, its energy (kinetic + stored, including
the Maxwell modes) never grows from one step to the next.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.linalg

from softmj import (
    Body,
    DivergenceError,
    Elastic,
    GeneralizedMaxwell,
    KelvinVoigt,
    Maxwell,
    Mesh,
    PiecewiseLinear,
    Simulation,
    State,
    ThreeElement,
    rectangle,
)

SIZE, THICKNESS, DENSITY = 0.3, 0.01, 1000.0
DT = 1e-3
#: Energy may "grow" by this fraction of its value at the release per step (round-off only).
GROWTH_RTOL = 1e-12


def pushed_square(material, n=6, density=DENSITY, release=0.2, **options):
    """Clamped n x n square, top middle nodes pushed 8 cm over 0.1 s, held, released."""
    mesh = rectangle(SIZE, SIZE, n, n)
    body = Body(mesh=mesh, material=material, density=density, thickness=THICKNESS)
    sim = Simulation(body, dt=DT, energy=True, **options)
    sim.fix("base", np.arange(n))
    top = np.arange(n * (n - 1), n * n)
    pushed = top[n // 2 - 1 : n // 2 + 1]
    path = ([0.0, 0.1, release], [[0.0, 0.0], [0.0, -0.08], [0.0, -0.08]])
    sim.prescribe("push", pushed, path, end=release)
    return sim, pushed


def run_and_watch(sim: Simulation, until: float, quiet_after: float):
    """Run; return (states, energies) and check energy never grows after `quiet_after`."""
    states, energies = [], []

    def observe(state: State) -> None:
        states.append(state)
        energies.append(sim.account.kinetic + sum(sim.account.stored.values()))

    sim.run(until, record=(), record_every=10**9, observe=observe)
    u = np.array([s.u for s in states])
    v = np.array([s.v for s in states])
    assert np.isfinite(u).all() and np.isfinite(v).all()
    t = np.array([s.t for s in states])
    quiet = np.array(energies)[t > quiet_after + 1e-9]
    growth = np.diff(quiet)
    assert growth.max() <= GROWTH_RTOL * quiet[0], (growth.max(), quiet[0])
    assert sim.account.balance_error() <= 1e-6
    return states, np.array(energies)


def test_relaxation_time_far_below_the_step():
    """tau = 1e-6 dt: the Maxwell mode is a dashpot c and its state is bounded by tau |w|."""
    E = 1e6
    c = 1e-6 * DT * E
    sim, pushed = pushed_square(Maxwell(E, c, 0.48))
    tau = sim.body.mode_taus[0]
    assert tau == pytest.approx(1e-6 * DT)
    states, _ = run_and_watch(sim, 0.5, quiet_after=0.2)
    zeta = np.array([s.zeta for s in states])
    w = np.array([s.w for s in states])
    # zeta_{n+1} = e^{-h/tau} zeta_n + tau (1 - e^{-h/tau}) w: never more than tau max|w|.
    assert np.abs(zeta).max() <= tau * np.abs(w).max() * (1 + 1e-12)
    # A nearly inviscid body (c = 1e-3 Pa s) keeps whatever shape it is pushed into.
    assert states[-1].u[2 * pushed + 1].mean() == pytest.approx(-0.08, abs=1e-4)


@pytest.mark.parametrize("nu", [0.499, 0.4999])
def test_nearly_incompressible(nu):
    sim, pushed = pushed_square(ThreeElement(1e6, 40.0, 2e6, nu))
    states, _ = run_and_watch(sim, 0.5, quiet_after=0.2)
    held = [s for s in states if s.t <= 0.2 + 1e-9]
    assert np.abs(held[-1].u[2 * pushed + 1] + 0.08).max() <= 1e-12
    assert np.abs(states[-1].u).max() <= 0.08 * (1 + 1e-9)


def test_stiff_material_with_gram_nodes():
    """E = 1e9 Pa on nodes of 0.2-1.1 g: omega_max h ~ 1500, still stable."""
    sim, pushed = pushed_square(ThreeElement(1e9, 40.0, 2e9, 0.48), n=10, density=100.0)
    body = sim.body
    masses = body.node_masses
    assert masses.max() <= 2e-3 and masses.min() >= 1e-4  # [kg]
    free = np.arange(2 * 10, body.n_dofs)
    K = body.matrix(body.spring_data + body.mode_data.sum(axis=0)).toarray()[np.ix_(free, free)]
    M = body.mass_matrix().toarray()[np.ix_(free, free)]
    omega_max = np.sqrt(scipy.linalg.eigh(K, M, eigvals_only=True).max())
    assert omega_max * DT > 1000.0
    states, _ = run_and_watch(sim, 0.5, quiet_after=0.2)
    assert np.abs(states[-1].u).max() <= 0.08 * (1 + 1e-9)


@pytest.mark.parametrize("alpha", [1e2, 1e4, 1e6, 1e8])
def test_constraint_attached_away_from_its_path(alpha):
    """A node sagging under gravity is grabbed at t = 0.1 by a path 1 cm to its side.

    The implicit integrator imposes e'' + 2 alpha e' + alpha^2 e = 0 by backward differences,
    whose solution from e_{-1} = e_0 is e_n = e_0 r^n (1 + n (1 - r)) with r = 1 / (1 + alpha h):
    monotone, and gone within a few steps for alpha h >> 1.
    """
    mesh = rectangle(SIZE, SIZE, 6, 6)
    body = Body(mesh=mesh, material=KelvinVoigt(1e6, 100.0, 0.45), density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=DT, alpha=alpha, gravity=(0.0, -9.81))
    sim.fix("base", np.arange(6))
    node, start = 35, 0.1
    path = PiecewiseLinear(np.array([start, 0.5]), np.array([[0.01, 0.0], [0.02, -0.01]]))
    sim.prescribe("grab", [node], path, start=start)
    records = sim.run(0.5, record=("u", "v", "multipliers"))
    t, u = np.array(records.t), records.array("u")
    assert np.isfinite(u).all() and np.isfinite(records.array("v")).all()
    for forces in records.fields["multipliers"]:
        assert all(np.isfinite(f).all() for f in forces.values())
    k0 = int(np.argmin(np.abs(t - start)))
    error = u[k0:, 2 * node : 2 * node + 2] - np.array([path.position(s) for s in t[k0:]])
    e0 = error[0]
    assert np.linalg.norm(e0) > 9e-3  # the grab starts ~1 cm away from the node
    r = 1.0 / (1.0 + alpha * DT)
    n = np.arange(len(error))[:, None]
    expected = e0 * r**n * (1.0 + n * (1.0 - r))
    np.testing.assert_allclose(error, expected, rtol=0, atol=1e-12 * np.abs(e0).max())
    norms = np.linalg.norm(error, axis=1)
    assert np.all(np.diff(norms) <= 1e-15)
    assert norms[-1] <= 1e-9 * norms[0]


def clamped_kelvin_voigt(integrator, dt, n=3, c=1.0):
    mesh = rectangle(0.1, 0.1, n, n)
    body = Body(mesh=mesh, material=KelvinVoigt(1e6, c, 0.3), density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=dt, integrator=integrator)
    sim.fix("base", np.arange(n))
    kick_end = 20 * dt
    sim.add_load("kick", [n * n - 1], lambda t: [[0.5, -1.0]] if t < kick_end else [[0.0, 0.0]])
    return sim, kick_end


@pytest.mark.parametrize(("integrator", "steps"), [("trapezoid", 100_000), ("implicit", 10_000)])
def test_long_free_vibration_never_gains_energy(integrator, steps):
    """A 3x3-node Kelvin-Voigt square, kicked and left alone for 1e5 steps.

    With the trapezoidal rule the only loss is the dashpot: E_n - E_{n+1} = h w^T C w exactly,
    so the body is still ringing at the end (c = 1 Pa s) and every step is checked.
    """
    dt = 1e-4
    sim, kick_end = clamped_kelvin_voigt(integrator, dt)
    body = sim.body
    M = body.mass_matrix().toarray()
    K = body.matrix(body.spring_data).toarray()
    C = body.matrix(body.dashpot_data).toarray()
    energy = np.zeros(steps + 1)
    loss = np.zeros(steps + 1)
    count = 0

    def observe(state: State) -> None:
        nonlocal count
        count += 1
        energy[count] = 0.5 * state.v @ M @ state.v + 0.5 * state.u @ K @ state.u
        loss[count] = dt * state.w @ C @ state.w

    sim.run(steps * dt, record=(), record_every=10**9, observe=observe)
    assert count == steps and np.isfinite(energy).all()
    first = int(round(kick_end / dt))
    free = energy[first:]
    assert free[0] > 0.0
    growth = np.diff(free) / free[:-1]
    assert growth.max() <= GROWTH_RTOL, growth.max()
    if integrator == "trapezoid":
        assert free[-1] >= 0.01 * free[0]  # still ringing after 10 s (measured 4%)
        drop = -np.diff(free)
        np.testing.assert_allclose(drop, loss[first + 1 :], rtol=1e-7, atol=1e-15 * free[0])


def sliver_mesh(aspect: float = 1e3) -> Mesh:
    """Two stacked squares; the middle edge carries a sliver of the given aspect ratio.

    Node 6 sits eps = L / aspect above the midpoint of the shared edge 2-3, so triangle
    (2, 3, 6) has base L and height eps; the other triangles fill the rest conformingly.
    """
    L = 0.1
    eps = L / aspect
    points = [[0, 0], [L, 0], [0, L], [L, L], [0, 2 * L], [L, 2 * L], [L / 2, L + eps]]
    cells = [[0, 1, 3], [0, 3, 2], [2, 3, 6], [3, 5, 6], [6, 5, 4], [2, 6, 4]]
    return Mesh(points=np.array(points, float), cells=np.array(cells))


@pytest.mark.parametrize("integrator", ["implicit", "trapezoid"])
@pytest.mark.parametrize("material", ["ThreeElement", "Elastic"])
def test_sliver_triangle(material, integrator):
    mesh = sliver_mesh()
    corners = mesh.points[mesh.cells[2]]
    edges = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)
    aspect = edges.max() ** 2 / (2 * mesh.signed_measures()[2])
    assert aspect == pytest.approx(1e3)
    assert mesh.signed_measures().sum() == pytest.approx(0.02)
    law = ThreeElement(1e6, 40.0, 2e6, 0.48) if material == "ThreeElement" else Elastic(1e6, 0.3)
    body = Body(mesh=mesh, material=law, density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=DT, integrator=integrator, energy=True)
    sim.fix("base", [0, 1])
    sim.prescribe("push", [4, 5], ([0, 0.1, 0.2], [[0, 0], [0, -0.02], [0, -0.02]]), end=0.2)
    states, _ = run_and_watch(sim, 1.0, quiet_after=0.2)
    assert np.abs(np.array([s.u for s in states])).max() <= 0.05


@pytest.mark.parametrize("integrator", ["implicit", "trapezoid"])
@pytest.mark.parametrize(
    "material",
    [
        ThreeElement(1e6, 40.0, 2e6, 0.48),
        Elastic(1e6, 0.3),
        GeneralizedMaxwell(1e5, [(1e6, 1e-4), (1e6, 0.05)], 0.45),
    ],
    ids=["ThreeElement", "Elastic", "GeneralizedMaxwell"],
)
def test_sudden_release_of_every_constraint(material, integrator):
    """Base and pusher all end at t = 0.3: the body flies free and keeps its momentum."""
    mesh = rectangle(SIZE, SIZE, 6, 6)
    body = Body(mesh=mesh, material=material, density=DENSITY, thickness=0.01)
    sim = Simulation(body, dt=DT, integrator=integrator)
    release = 0.3
    sim.fix("base", np.arange(6), end=release)
    path = ([0.0, 0.1, 0.2], [[0.0, 0.0], [0.01, -0.05], [0.01, -0.05]])
    sim.prescribe("push", [32, 33], path, end=release)
    M = body.mass_matrix()
    times, momenta, states = [], [], []

    def observe(state: State) -> None:
        times.append(state.t)
        momenta.append((M @ state.v).reshape(-1, 2).sum(axis=0))
        states.append(state)

    sim.run(1.0, record=(), record_every=10**9, observe=observe)
    t = np.array(times)
    u = np.array([s.u for s in states])
    v = np.array([s.v for s in states])
    assert np.isfinite(u).all() and np.isfinite(v).all()
    free = t >= release - 1e-9
    assert not states[-1].multipliers  # no constraint is active any more
    assert np.abs(u[-1, : 2 * 6]).max() > 1e-6  # the former base moves
    scale = body.total_mass() * np.abs(v[free]).max()
    drift = np.abs(np.array(momenta)[free] - momenta[int(np.argmax(free))]).max()
    assert drift <= 1e-11 * scale, drift / scale
    assert np.abs(u).max() < 10 * SIZE


def test_symplectic_euler_far_above_its_limit_diverges_with_a_clear_message():
    mesh = rectangle(SIZE, SIZE, 6, 6)
    body = Body(
        mesh=mesh, material=Elastic(1e6, 0.3), density=DENSITY, thickness=0.01, name="dough"
    )
    # omega_max = 3.2e3 rad/s here: dt = 1e-2 is 16x over the limit 2 / omega_max = 6.2e-4 s.
    sim = Simulation(body, dt=1e-2, integrator="symplectic_euler")
    sim.fix("base", np.arange(6))
    sim.add_load("poke", [33], [[0.0, -1.0]])
    with pytest.raises(DivergenceError) as caught:
        sim.run(1.0)
    message = str(caught.value)
    assert "'dough'" in message
    step = re.search(r"step (\d+)", message)
    assert step is not None and int(step.group(1)) == sim.state.step + 1
    assert re.search(r"\bu\b", message)  # the quantity
    assert np.isfinite(sim.state.u).all()  # the diverged state was not accepted


def test_largest_magnitude_is_nan_on_any_non_finite_entry_and_exact_otherwise() -> None:
    """The per-step divergence check's one pass: max |v| over any shape (0 when empty), NaN
    if an entry is NaN or inf, and finite for finite entries whose sum would overflow."""
    from softmj.core.validate import largest_magnitude

    assert largest_magnitude(np.array([1.0, -3.5, 2.0])) == 3.5
    assert largest_magnitude(np.array([[0.5, -2.0], [1.0, 0.0]])) == 2.0
    assert largest_magnitude(np.zeros((0, 4))) == 0.0
    assert largest_magnitude(np.array([1e308, 1e308, -1e308])) == 1e308
    for bad in (np.nan, np.inf, -np.inf):
        assert np.isnan(largest_magnitude(np.array([[0.0, 1.0], [bad, 2.0]])))
