"""A planar finger pushes a 2D rheological block on a table, holds, withdraws: the dent stays.

The MuJoCo model is models/pusher_planar.xml (a finger whose x-z section is an 8 mm disc, on
servoed x and z slides). The soft body is a 6 cm x 3 cm block of dough-like material, 2 cm
thick (plane strain), resting on the table under gravity; table contact is ordinary contact
with the static table geom (friction 0.5). The finger settles, presses `depth` into the top
centre, holds, withdraws and the block rests. A three-element or Maxwell body keeps a dent;
an elastic one springs back.

Outputs of `run` (plain data): peak_force_N (largest vertical force between finger and
block), residual_depth_mm (dent at the top centre at the end, relative to the top corners and
to the state before the push), max_action_reaction_rel (largest relative mismatch over all
steps between what the block received from each MuJoCo body and minus what was applied to it),
steps, wall_s and the per-step cost split in ms.
"""

from __future__ import annotations

import time

import numpy as np

from softmj import Body, Elastic, KelvinVoigt, Maxwell, Placement, ThreeElement, rectangle
from softmj.coupling import (
    CoSimulation,
    Phase,
    ScenarioRunner,
    SoftBodySpec,
    action_reaction_mismatch,
)
from softmj.resources import model_path

WIDTH, HEIGHT, THICKNESS = 0.06, 0.03, 0.02  # [m]
E, NU, DENSITY = 7e4, 0.45, 1100.0  # [Pa], [-], [kg/m^3]
FINGER_RADIUS = 0.008  # [m], the disc of pusher_planar.xml
DEPTH = 5e-3  # [m], how far the finger presses into the top by default
#: Materials by name: dough-like constants (relaxation/flow time c2 / E ~ 1.4 s).
MATERIALS = {
    "three_element": lambda: ThreeElement(E, 5.0, 1e5, NU),
    "maxwell": lambda: Maxwell(E, 1e5, NU),
    "kelvin_voigt": lambda: KelvinVoigt(E, 50.0, NU),
    "elastic": lambda: Elastic(E, NU),
}
#: Phase durations [s] at duration = 3.7 s: settle, press, hold, withdraw, rest.
PHASES = (0.2, 1.0, 1.0, 0.5, 1.0)


def build(
    material: str,
    dt: float,
    nodes: tuple[int, int] = (25, 13),
    friction: float | None = None,
) -> CoSimulation:
    """The co-simulation: pusher_planar.xml and the block, its base centred at x = 0 on z = 0.

    `friction` is the block's own coefficient (the pair takes the larger of it and the
    geom's, MuJoCo's rule); None leaves the table's 0.5 and the finger's 0.5.
    """
    if material not in MATERIALS:
        raise ValueError(f"unknown material {material!r}; valid: {sorted(MATERIALS)}")
    mesh = rectangle(WIDTH, HEIGHT, *nodes, diagonal="alternating", origin=(-WIDTH / 2, 0.0))
    body = Body(
        mesh=mesh,
        material=MATERIALS[material](),
        density=DENSITY,
        thickness=THICKNESS,
        name="block",
    )
    spec = SoftBodySpec(name="block", body=body, placement=Placement.planar(), friction=friction)
    model = model_path("pusher_planar.xml")
    return CoSimulation(model, [spec], dt=dt, contact_options={"rtol": 1e-6}, record=False)


def scenario(depth: float, duration: float) -> list[Phase]:
    """Settle, press `depth` [m] into the top centre, hold, withdraw, rest (total `duration`)."""
    scale = duration / sum(PHASES)
    settle, press, hold, withdraw, rest = (scale * p for p in PHASES)
    pressed = HEIGHT + FINGER_RADIUS - depth  # finger axis height at full depth
    above = HEIGHT + FINGER_RADIUS + 0.004
    return [
        Phase(settle, targets={"act_z": above}, interpolation="smooth", name="settle"),
        Phase(press, targets={"act_z": pressed}, interpolation="smooth", name="press"),
        Phase(hold, name="hold"),
        Phase(withdraw, targets={"act_z": above + 0.01}, interpolation="smooth", name="withdraw"),
        Phase(rest, name="rest"),
    ]


def _dent(u: np.ndarray, centre: int, corners: np.ndarray) -> float:
    """Depth [m] of the top centre below the mean of the top corners (displacements)."""
    uy = u.reshape(-1, 2)[:, 1]
    return float(uy[corners].mean() - uy[centre])


def run(
    material: str = "three_element",
    duration: float = sum(PHASES),
    dt: float = 1e-3,
    depth: float = DEPTH,
    nodes: tuple[int, int] = (25, 13),
    friction: float | None = None,
) -> dict:
    """Run the push and return the measurements (see the module docstring).

    With the table's friction (0.5) the base slips outwards a little under the push and
    friction keeps part of that slip, so even an elastic block keeps a small residual
    (0.05 mm at the defaults); with sticking friction (e.g. friction=3) it keeps none."""
    cosim = build(material, dt, nodes, friction)
    mesh = cosim.soft("block").spec.body.mesh
    top = np.flatnonzero(np.isclose(mesh.points[:, 1], HEIGHT))
    centre = int(top[np.argmin(np.abs(mesh.points[top, 0]))])
    corners = top[np.isclose(np.abs(mesh.points[top, 0]), WIDTH / 2)]
    finger = cosim.mujoco.id("body", "finger")
    phases = scenario(depth, duration)
    press_start = phases[0].duration
    peak, mismatch, before = 0.0, 0.0, 0.0

    def observe(c: CoSimulation) -> None:
        nonlocal peak, mismatch, before
        record = c.last
        mismatch = max(mismatch, action_reaction_mismatch(record))
        peak = max(peak, abs(record.bodies["block"].force_from(finger)[2]))
        if abs(c.time - press_start) < 0.5 * dt:
            before = _dent(c.soft("block").state.u, centre, corners)

    start = time.perf_counter()
    ScenarioRunner(cosim, phases).run(observe=observe)
    wall = time.perf_counter() - start
    residual = _dent(cosim.soft("block").state.u, centre, corners) - before
    return {
        "material": material,
        "peak_force_N": float(peak),
        "residual_depth_mm": 1e3 * residual,
        "max_action_reaction_rel": mismatch,
        "steps": cosim.step_index,
        "wall_s": wall,
        "ms_per_step": cosim.timings.per_step_ms(),
    }
