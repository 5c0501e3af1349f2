"""Integrators against a tight reference: observed orders on a smooth problem, agreement on a push.

Smooth problem: a 2D plane-strain block 0.1 m x 0.05 m (5 x 3 nodes, thickness 0.01 m) with its
base fixed, made of a spring, a dashpot and a Maxwell branch in parallel (so every part of the
normal form, K u, C v and a mode zeta, is exercised), set moving by a smooth initial velocity
that vanishes on the base. Nothing is switched or kinked, so the solution is smooth and each
integrator's error falls at its order. The reference is scipy's Radau at rtol 1e-11 (itself
checked against expm(J t) y0, exact for this linear system). alpha = 1e2 keeps the Baumgarte
rows out of the explicit stability limit (the fixed DOFs start and stay on their path).

Push problem (lecture-like): the middle node of the top edge is pushed down 5 mm over 0.04 s,
held, and released at 0.1 s; the block rings and settles. Every integrator must agree with the
implicit one at small dt within a loose tolerance; the gap is backward Euler's first-order
numerical damping, which the test shows halving with dt.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from softmj import (
    Body,
    Dashpot,
    Material,
    MaxwellBranch,
    Simulation,
    Spring,
    StandardLinearSolid,
    lame,
    rectangle,
)
from softmj.core.integrators import Reference
from softmj.core.integrators.firstorder import FirstOrderSystem

WIDTH, HEIGHT, NU = 0.1, 0.05, 0.3
MESH = rectangle(WIDTH, HEIGHT, 5, 3)
BASE = MESH.nodes_in_box((-1.0, -1e-9), (1.0, 1e-9))

# Smooth problem -------------------------------------------------------------------------------

E, C, E1, TAU = 1.0e4, 2.0, 5.0e3, 0.05  # [Pa], [Pa s], [Pa], [s]
SMOOTH_BODY = Body(
    mesh=MESH,
    material=Material(
        (
            Spring(k=lame(E, NU)),
            Dashpot(c=lame(C, NU, "c")),
            MaxwellBranch(k=lame(E1, NU), c=lame(E1 * TAU, NU, "c")),
        ),
        name="spring+dashpot+maxwell",
    ),
    density=1000.0,
    thickness=0.01,
)
V0 = 0.05  # [m/s]
T_SMOOTH = 0.1  # [s]
COMPARE_EVERY = 4e-3  # [s]: errors are taken at these times


def initial_velocity() -> np.ndarray:
    """v = (V0 sin(pi y / 2H), 0.3 V0 y / H) [m/s], zero on the base, shape (n_dofs,)."""
    y = MESH.points[:, 1]
    v = np.stack([V0 * np.sin(0.5 * np.pi * y / HEIGHT), 0.3 * V0 * y / HEIGHT], axis=1)
    return v.ravel()


def smooth_simulation(integrator, dt: float) -> Simulation:
    sim = Simulation(SMOOTH_BODY, dt=dt, integrator=integrator, alpha=1e2)
    sim.fix("base", BASE)
    sim.state = sim.state.evolve(v=initial_velocity())
    return sim


def smooth_run(integrator, dt: float) -> np.ndarray:
    """u at t = 0, 4 ms, ..., 0.1 s [m], shape (26, n_dofs)."""
    every = int(round(COMPARE_EVERY / dt))
    assert abs(every * dt - COMPARE_EVERY) < 1e-12
    return smooth_simulation(integrator, dt).run(T_SMOOTH, record_every=every).array("u")


@pytest.fixture(scope="module")
def reference() -> np.ndarray:
    return smooth_run(Reference("Radau", rtol=1e-11, atol=1e-14), COMPARE_EVERY)


def relative_error(u: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(u - ref).max() / np.abs(ref).max())


def test_reference_is_exact_for_the_linear_system(reference):
    """Radau (rtol 1e-11) against the matrix exponential of the constant Jacobian."""
    sim = smooth_simulation("implicit", COMPARE_EVERY)
    system = FirstOrderSystem(sim.problem, sim.problem.constraints.active(0.0), "expm")
    jacobian = system.jacobian()
    y0 = system.pack(sim.state.u, sim.state.v, sim.state.zeta)
    times = COMPARE_EVERY * np.arange(reference.shape[0])
    step = scipy.linalg.expm(jacobian * COMPARE_EVERY)
    exact, y = [], y0
    for _ in times:
        exact.append(system.unpack(y)[0].copy())
        y = step @ y
    assert relative_error(reference, np.array(exact)) < 1e-10


#: integrator name -> (expected order, three dt [s] in its asymptotic and stable range)
ORDERS = {
    "symplectic_euler": (1.0, (5e-4, 2.5e-4, 1.25e-4)),
    "rk4": (4.0, (2e-3, 1e-3, 5e-4)),
    "trapezoid": (2.0, (1e-3, 5e-4, 2.5e-4)),
    "implicit": (1.0, (2.5e-4, 1.25e-4, 6.25e-5)),
}


@pytest.mark.parametrize("name", list(ORDERS))
def test_observed_order_on_a_smooth_problem(name, reference):
    """Error (max over t of |u - u_ref| / max |u_ref|) at three dt halving: the observed
    order log2(e(dt) / e(dt/2)) is the method's within 0.2 for both pairs."""
    expected, dts = ORDERS[name]
    errors = [relative_error(smooth_run(name, dt), reference) for dt in dts]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all(np.abs(orders - expected) < 0.2), (errors, orders)
    assert errors[-1] > 1e-9  # still far above the reference's own error


def test_radau_and_bdf_agree_with_each_other(reference):
    """The two named reference integrators (default tolerances) agree with each other and with
    the tight reference."""
    radau = smooth_run("radau", COMPARE_EVERY)
    bdf = smooth_run("bdf", COMPARE_EVERY)
    assert relative_error(bdf, radau) < 1e-6
    assert relative_error(radau, reference) < 1e-6
    assert relative_error(bdf, reference) < 1e-6


# Push problem -------------------------------------------------------------------------------

PUSH_BODY = Body(
    mesh=MESH,
    material=StandardLinearSolid(1.0e4, 5.0e3, 5.0e3 * 0.05, NU),
    density=1000.0,
    thickness=0.01,
)
TOP_MIDDLE = MESH.nodes_in_box((WIDTH / 2 - 1e-9, HEIGHT - 1e-9), (WIDTH / 2 + 1e-9, HEIGHT + 1e-9))
T_PUSH, RECORD = 0.2, 1e-3  # [s]


def push_run(integrator, dt: float) -> np.ndarray:
    """u every 1 ms over 0.2 s [m]: push 5 mm over 0.04 s, hold, release at 0.1 s."""
    sim = Simulation(PUSH_BODY, dt=dt, integrator=integrator, alpha=1e4)
    sim.fix("base", BASE)
    sim.prescribe("push", TOP_MIDDLE, ([0.0, 0.04], [0.0, -0.005]), components=(1,), end=0.1)
    return sim.run(T_PUSH, record_every=int(round(RECORD / dt))).array("u")


@pytest.fixture(scope="module")
def push_runs() -> dict[str, np.ndarray]:
    return {
        "implicit": push_run("implicit", 2.5e-5),
        "implicit(2dt)": push_run("implicit", 5e-5),
        "trapezoid": push_run("trapezoid", 1e-4),
        "symplectic_euler": push_run("symplectic_euler", 5e-5),
        "rk4": push_run("rk4", 1e-4),
        "radau": push_run(Reference("Radau", rtol=1e-7, atol=1e-11), RECORD),
        "bdf": push_run(Reference("BDF", rtol=1e-7, atol=1e-11), RECORD),
    }


#: largest error relative to max |u| of each run against Radau (measured: 1.3e-3, 4.1e-3,
#: 1.7e-5, 8.8e-7; backward Euler 3.1e-2 at 2.5e-5 s and 5.4e-2 at 5e-5 s).
PUSH_TOLERANCE_VS_RADAU = {
    "trapezoid": 3e-3,
    "symplectic_euler": 1e-2,
    "rk4": 1e-4,
    "bdf": 1e-5,
}


@pytest.mark.parametrize("name", ["trapezoid", "symplectic_euler", "rk4", "radau", "bdf"])
def test_integrators_agree_with_implicit_on_the_push(name, push_runs):
    """Within 5% of max |u| of the implicit run at dt = 25 us, over push, hold and release."""
    assert relative_error(push_runs[name], push_runs["implicit"]) < 5e-2


@pytest.mark.parametrize("name", list(PUSH_TOLERANCE_VS_RADAU))
def test_integrators_agree_with_radau_on_the_push(name, push_runs):
    assert relative_error(push_runs[name], push_runs["radau"]) < PUSH_TOLERANCE_VS_RADAU[name]


def test_implicit_gap_on_the_push_is_first_order_damping(push_runs):
    """Backward Euler's distance to Radau falls by about 2 when dt halves (first order)."""
    coarse = relative_error(push_runs["implicit(2dt)"], push_runs["radau"])
    fine = relative_error(push_runs["implicit"], push_runs["radau"])
    assert 1.4 < coarse / fine < 2.2, (coarse, fine)


def test_a_constraint_set_met_again_steps_on_its_kept_factorization() -> None:
    """A clamp on the top held for a while, then gone (fix with an end time): the step after
    it uses the factorization made before it (no third one), and the run matches one whose
    integrator factors every set afresh (a new integrator per phase), to the bit."""
    from softmj.core.integrators.implicit import Implicit

    top = MESH.nodes_in_box((-1.0, HEIGHT - 1e-9), (1.0, HEIGHT + 1e-9))

    def run(fresh: bool) -> tuple[np.ndarray, int]:
        sim = smooth_simulation("implicit", 1e-3)
        sim.fix("clamp", top, start=0.005, end=0.012)
        made = 0
        for step in range(20):
            if fresh and step in (5, 12):  # a new integrator: nothing kept
                made += sim.integrator.factorizations
                sim.integrator = Implicit(1.0)
            sim.step()
        return sim.state.u, made + sim.integrator.factorizations

    kept, made_kept = run(fresh=False)
    fresh, made_fresh = run(fresh=True)
    assert (made_kept, made_fresh) == (2, 3)
    np.testing.assert_array_equal(kept, fresh)
