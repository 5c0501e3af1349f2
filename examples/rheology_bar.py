"""A homogeneous FE bar in uniaxial stress: relaxation, creep and creep-recovery of each preset.

A 3D box of P1 tetrahedra (default 4 x 2 x 2 nodes, 0.1 m x 0.05 m x 0.05 m) rests on roller
supports: the x = 0 face has u_x = 0, the y = 0 face u_y = 0 and the z = 0 face u_z = 0. Every
branch of every preset shares one Poisson ratio, so the stress is uniaxial and uniform and the
3D response is exactly the preset's 1D law in E and its viscosities; the body is quasi-static
(inertia off), as the 1D laws are. This is a real FE run (`softmj.Simulation`), not a formula:

* relaxation: u_x of the x = L face follows a ramp to eps0 L over [0, t_ramp] and is held; the
  stress is the reaction (the sum of that constraint's multipliers) over the face area;
* creep: the consistent nodal forces of a uniform traction (area / 3 of each facet to each of
  its vertices) ramp to sigma0 over [0, t_ramp] and are held; strain = mean u_x of the face / L;
* recovery: the creep load is held until t_unload, ramped down over [t_unload, t_unload +
  t_ramp] and left at zero, so the strain recovers (fully or up to a residual).

    python examples/rheology_bar.py --preset Maxwell --test creep --times 0 0.2 1 2 --json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

import numpy as np

from softmj import (
    Body,
    Elastic,
    GeneralizedMaxwell,
    KelvinVoigt,
    Material,
    Maxwell,
    Mesh,
    Simulation,
    StandardLinearSolid,
    State,
    ThreeElement,
    box,
    element_strain,
)

#: 1D constants of each preset: moduli [Pa], viscosities [Pa s], relaxation times [s].
PARAMETERS: dict[str, dict[str, object]] = {
    "Elastic": {"E": 1.0e5},
    "KelvinVoigt": {"E": 1.0e5, "c": 1.0e5},
    "Maxwell": {"E": 1.0e5, "c": 1.0e5},
    "ThreeElement": {"E": 1.0e5, "c1": 5.0e4, "c2": 2.0e5},
    "StandardLinearSolid": {"E_inf": 5.0e4, "E1": 1.0e5, "c1": 1.0e5},
    "GeneralizedMaxwell": {"E_inf": 5.0e4, "terms": [(1.0e5, 0.5), (5.0e4, 2.0)]},
}
PRESETS = tuple(PARAMETERS)
TESTS = ("relaxation", "creep", "recovery")

NU = 0.3  # Poisson ratio shared by every branch [-]
SIZE = (0.1, 0.05, 0.05)  # Lx, Ly, Lz [m]
COUNTS = (4, 2, 2)  # nodes along x, y, z
EPS0 = 0.01  # held strain of the relaxation test [-]
SIGMA0 = 1.0e3  # held stress of the creep tests [Pa]
T_RAMP = 0.2  # ramp duration [s]
T_UNLOAD = 1.0  # start of the unloading ramp of the recovery test [s]
DENSITY = 1000.0  # [kg/m^3]; unused quasi-statically but a Body needs one


def material(preset: str, nu: float = NU, parameters: dict[str, object] | None = None) -> Material:
    """The named preset with PARAMETERS[preset] (or `parameters`) and Poisson ratio nu."""
    if preset not in PARAMETERS:
        raise ValueError(f"unknown preset {preset!r}; valid: {list(PRESETS)}")
    p = dict(PARAMETERS[preset] if parameters is None else parameters)
    if preset == "Elastic":
        return Elastic(p["E"], nu)
    if preset == "KelvinVoigt":
        return KelvinVoigt(p["E"], p["c"], nu)
    if preset == "Maxwell":
        return Maxwell(p["E"], p["c"], nu)
    if preset == "ThreeElement":
        return ThreeElement(p["E"], p["c1"], p["c2"], nu)
    if preset == "StandardLinearSolid":
        return StandardLinearSolid(p["E_inf"], p["E1"], p["c1"], nu)
    return GeneralizedMaxwell(p["E_inf"], p["terms"], nu)


def history_table(
    test: str, amplitude: float, t_ramp: float, t_unload: float
) -> tuple[np.ndarray, np.ndarray]:
    """(times [s], values) of the piecewise-linear driving history: ramp, hold, maybe unload."""
    if test in ("relaxation", "creep"):
        return np.array([0.0, t_ramp]), np.array([0.0, amplitude])
    if test == "recovery":
        if t_unload < t_ramp:
            raise ValueError(f"t_unload must be >= t_ramp, got {t_unload} < {t_ramp}")
        times = np.array([0.0, t_ramp, t_unload, t_unload + t_ramp])
        return times, np.array([0.0, amplitude, amplitude, 0.0])
    raise ValueError(f"unknown test {test!r}; valid: {list(TESTS)}")


def history(test: str, t: float, amplitude: float, t_ramp: float, t_unload: float) -> float:
    """The driving value at time t [s]: face displacement eps L [m] (relaxation) or stress [Pa].

    t_ramp = 0 (creep and recovery only) is a step: amplitude on [0, t_unload), 0 after.
    """
    if t_ramp == 0.0:
        return amplitude if (test == "creep" or t < t_unload) else 0.0
    table_t, table_v = history_table(test, amplitude, t_ramp, t_unload)
    return float(np.interp(t, table_t, table_v))


def face_load_weights(mesh: Mesh, face_nodes: np.ndarray, x_face: float) -> np.ndarray:
    """Consistent nodal forces [N] of a unit uniform traction on the x = x_face face.

    Each boundary triangle on the face gives area / 3 to each vertex (exact for P1 and a
    uniform traction). Returns weights [m^2] for `face_nodes`, shape (len(face_nodes),).
    """
    facets = mesh.boundary_facets()
    on_face = np.all(np.abs(mesh.points[facets, 0] - x_face) < 1e-9, axis=1)
    facets = facets[on_face]
    a, b, c = (mesh.points[facets[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    per_node = np.zeros(mesh.n_nodes)
    np.add.at(per_node, facets.ravel(), np.repeat(areas / 3.0, 3))
    return per_node[face_nodes]


def _steps_of(times: Sequence[float], dt: float, what: str) -> list[int]:
    steps = []
    for t in times:
        n = int(round(float(t) / dt))
        if n < 0 or abs(n * dt - float(t)) > 1e-9 * max(dt, abs(float(t))):
            raise ValueError(f"{what} {t} s is not a whole number of steps of dt={dt} s")
        steps.append(n)
    return steps


def run(
    preset: str,
    test: str,
    times: Sequence[float],
    dt: float,
    *,
    integrator: str = "implicit",
    eps0: float = EPS0,
    sigma0: float = SIGMA0,
    t_ramp: float = T_RAMP,
    t_unload: float = T_UNLOAD,
    nu: float = NU,
    size: tuple[float, float, float] = SIZE,
    counts: tuple[int, int, int] = COUNTS,
    parameters: dict[str, object] | None = None,
) -> dict:
    """Simulate one test of one preset and return its histories at `times`.

    Args:
        preset: a key of PARAMETERS. test: "relaxation", "creep" or "recovery".
        times: output times [s], each a whole number of steps (0 gives the rest state).
        dt: step [s]; t_ramp (and t_unload) must be whole numbers of steps, so the kinks of the
            driving history fall on step boundaries.
        integrator: a softmj integrator name ("implicit" or "trapezoid"; quasi-static).
        eps0: held strain of the relaxation test [-]. sigma0: held creep stress [Pa].
        t_ramp: ramp duration [s]; 0 applies a creep load as a step (see `history`).
        t_unload: start of the unloading ramp [s] (recovery).
        nu: Poisson ratio [-]. size: box extents [m]. counts: nodes per axis.
        parameters: overrides PARAMETERS[preset].

    Returns:
        A JSON-ready dict: preset, test, integrator, dt, times [s], strain [-] and stress [Pa]
        per time (the driven one is the imposed history as the body sees it), the lateral
        strain [-] (-nu times the axial one for a uniaxial state) and nonuniformity, the
        largest deviation of any element's axial strain from the mean [-].
    """
    if test not in TESTS:
        raise ValueError(f"unknown test {test!r}; valid: {list(TESTS)}")
    if t_ramp < 0 or (t_ramp == 0 and test == "relaxation"):
        raise ValueError(f"t_ramp must be > 0 (>= 0 for a step load), got {t_ramp}")
    _steps_of([t_ramp] + ([t_unload] if test == "recovery" else []), dt, "ramp time")
    wanted = _steps_of(times, dt, "output time")
    mesh = box(size, counts)
    length, area = size[0], size[1] * size[2]
    body = Body(mesh=mesh, material=material(preset, nu, parameters), density=DENSITY)
    sim = Simulation(body, dt=dt, integrator=integrator, inertia=False)
    x = mesh.points
    sim.fix("roller_x0", np.flatnonzero(np.abs(x[:, 0]) < 1e-9), components=(0,))
    sim.fix("roller_y0", np.flatnonzero(np.abs(x[:, 1]) < 1e-9), components=(1,))
    sim.fix("roller_z0", np.flatnonzero(np.abs(x[:, 2]) < 1e-9), components=(2,))
    face = np.flatnonzero(np.abs(x[:, 0] - length) < 1e-9)
    amplitude = eps0 * length if test == "relaxation" else sigma0
    if test == "relaxation":
        sim.prescribe(
            "pull", face, history_table(test, amplitude, t_ramp, t_unload), components=(0,)
        )
    else:
        weights = face_load_weights(mesh, face, length)
        if not np.isclose(weights.sum(), area, rtol=1e-12):
            raise RuntimeError(f"face weights sum to {weights.sum()} m^2, not the area {area}")
        unit = np.zeros((face.size, 3))
        unit[:, 0] = weights

        def load(t: float) -> np.ndarray:
            return unit * history(test, t, amplitude, t_ramp, t_unload)

        sim.add_load("traction", face, load)

    top = np.flatnonzero(np.abs(x[:, 1] - size[1]) < 1e-9)
    captured: dict[int, dict[str, float]] = {}

    def capture(state: State) -> None:
        if state.step not in wanted_set:
            return
        u = state.u.reshape(-1, 3)
        strain = float(u[face, 0].mean() / length)
        if test == "relaxation":
            stress = float(state.multipliers["pull"].sum() / area) if state.step else 0.0
        else:
            stress = history(test, state.t, amplitude, t_ramp, t_unload)
        lateral = float(u[top, 1].mean() / size[1])
        cell_strain = element_strain(body, state.u)[:, 0]
        captured[state.step] = {
            "t": float(state.t),
            "strain": strain,
            "stress": stress,
            "lateral": lateral,
            "nonuniformity": float(np.abs(cell_strain - strain).max()),
        }

    wanted_set = set(wanted)
    capture(sim.state)
    sim.run(until=max(wanted) * dt, record=(), observe=capture)
    rows = [captured[n] for n in wanted]
    return {
        "preset": preset,
        "test": test,
        "integrator": integrator,
        "dt": dt,
        "nu": nu,
        "parameters": {k: v for k, v in (parameters or PARAMETERS[preset]).items()},
        "eps0": eps0 if test == "relaxation" else None,
        "sigma0": sigma0 if test != "relaxation" else None,
        "t_ramp": t_ramp,
        "t_unload": t_unload if test == "recovery" else None,
        "times": [row["t"] for row in rows],
        "strain": [row["strain"] for row in rows],
        "stress": [row["stress"] for row in rows],
        "lateral_strain": [row["lateral"] for row in rows],
        "nonuniformity": max(row["nonuniformity"] for row in rows),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=PRESETS, default="Maxwell")
    parser.add_argument("--test", choices=TESTS, default="relaxation")
    parser.add_argument(
        "--times", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.5, 1.0, 1.5, 2.0]
    )
    parser.add_argument("--dt", type=float, default=1e-2)
    parser.add_argument("--integrator", choices=("implicit", "trapezoid"), default="implicit")
    parser.add_argument("--json", action="store_true", help="print one JSON object last")
    args = parser.parse_args(argv)
    try:
        result = run(args.preset, args.test, args.times, args.dt, integrator=args.integrator)
    except ValueError as error:
        parser.error(str(error))
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{args.preset} {args.test} ({args.integrator}, dt={args.dt} s)")
        print(f"{'t [s]':>10} {'strain [-]':>14} {'stress [Pa]':>14}")
        for t, e, s in zip(result["times"], result["strain"], result["stress"], strict=True):
            print(f"{t:10.4f} {e:14.6e} {s:14.6e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
