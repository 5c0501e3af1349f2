"""`softmj bench conserving`: what the energy-momentum step (`Implicit(theta=0.5,
rotations="energy-momentum")`) costs against the midpoint rule's Newton step
(rotations="newton") on the same body, and what each keeps of the energy.

Cases: a free elastic corotational box (E = 1e5 Pa, nu = 0.3, 1000 kg/m^3) of 6x6x6 (quick)
or 10x10x10 nodes, stretched by 5 % along x and spinning at (3, 5, 20) rad/s, at dt = 1 ms
(0.02 rad a step) and 10 ms (0.2 rad). Per case and step kind, in alternating rounds in this
one process: us per step (after the first, which makes the kept factor), the ratio of the
energy-momentum step to the Newton step, Newton iterations (element passes) a step, and the
largest |E / E_0 - 1| of kinetic + stored energy over the measured steps.
"""

from __future__ import annotations

import time

import numpy as np

from softmj.core.body import Body
from softmj.core.energy import held_energy
from softmj.core.integrators import Implicit
from softmj.core.meshgen import box
from softmj.core.rheology import Elastic
from softmj.core.simulation import Simulation

KINDS = ("newton", "energy-momentum")
SPIN = (3.0, 5.0, 20.0)  # [rad/s]


def spinning_box(n: int, dt: float, rotations: str) -> Simulation:
    """The case's body (module docstring) ready to step."""
    mesh = box((0.1, 0.1, 0.1), (n, n, n), origin=(-0.05, -0.05, -0.05))
    body = Body(mesh=mesh, material=Elastic(1e5, 0.3), density=1000.0, kinematics="corotational")
    sim = Simulation(body, dt=dt, integrator=Implicit(theta=0.5, rotations=rotations))
    x = mesh.points * [1.05, 0.975, 1.0]
    v = np.cross(SPIN, x).ravel()
    sim.state = sim.state.evolve(u=(x - mesh.points).ravel(), v=v, w=v.copy())
    return sim


def measure(sim: Simulation, steps: int, start: float) -> tuple[float, float, float]:
    """Seconds per step over `steps` steps, Newton iterations a step, and the largest relative
    energy change from `start` [J] after each."""
    seconds, iterations, drift = 0.0, 0, 0.0
    for _ in range(steps):
        began = time.perf_counter()
        sim.step()
        seconds += time.perf_counter() - began
        iterations += sim.integrator.kept_solver()[1].sweeps
        drift = max(drift, abs(held_energy(sim.problem, sim.state) / start - 1.0))
    return seconds / steps, iterations / steps, drift


def run(quick: bool = False) -> dict:
    n, rounds, steps = (6, 2, 5) if quick else (10, 3, 10)
    out = {}
    for dt in (1e-3, 1e-2):
        sims = {kind: spinning_box(n, dt, kind) for kind in KINDS}
        starts = {kind: held_energy(sim.problem, sim.state) for kind, sim in sims.items()}
        for sim in sims.values():
            sim.step()  # makes the kept factor
        best = dict.fromkeys(KINDS, float("inf"))
        passes, drifts = dict.fromkeys(KINDS, 0.0), dict.fromkeys(KINDS, 0.0)
        for _ in range(rounds):
            for kind, sim in sims.items():
                seconds, iterations, drift = measure(sim, steps, starts[kind])
                best[kind] = min(best[kind], seconds)
                passes[kind] = iterations
                drifts[kind] = max(drifts[kind], drift)
        out[f"box {n}x{n}x{n} dt={dt * 1e3:g} ms"] = {
            "n_dofs": sims["newton"].body.n_dofs,
            "steps": 1 + rounds * steps,
            "us_per_step": {kind: 1e6 * best[kind] for kind in KINDS},
            "x_newton": best["energy-momentum"] / best["newton"],
            "passes_per_step": passes,
            "energy_drift": drifts,
        }
    return out


def report(result: dict) -> str:
    """A plain-text rendering of `run`'s result."""
    lines = ["Energy-momentum step against the midpoint rule's Newton step (trapezoid)"]
    for case, row in result.items():
        us, passes, drift = row["us_per_step"], row["passes_per_step"], row["energy_drift"]
        lines.append(
            f"  {case} ({row['n_dofs']} dofs, {row['steps']} steps): energy-momentum "
            f"{us['energy-momentum']:.0f} us/step ({row['x_newton']:.2f}x newton's "
            f"{us['newton']:.0f}); passes a step {passes['energy-momentum']:.1f} against "
            f"{passes['newton']:.1f}; energy drift {drift['energy-momentum']:.1e} against "
            f"{drift['newton']:.1e}"
        )
    return "\n".join(lines)
