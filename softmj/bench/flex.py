"""MuJoCo's own flex (dim 3) on a given tet mesh: cost per step and stability, as a baseline.

Each call builds an MJCF string holding a raw ``<deformable><flex dim="3">`` on exactly the given
nodes and tetrahedra: one body with three world-axis slide joints per free node (mass lumped
from the cells, ``density * volume / 4`` per cell corner), fixed nodes as vertices of the world
body, ``<elasticity young= poisson= damping=>`` (MuJoCo's Saint Venant-Kirchhoff with Rayleigh
damping), flex contacts off, gravity on. It then steps the model and reports seconds per step,
whether it stayed stable, and MuJoCo's warning counts (``mjData.warning``): MuJoCo does not
raise on divergence, it resets the state and bumps a warning counter.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import mujoco
import numpy as np

from softmj.core.meshgen import box
from softmj.errors import MaterialError, MeshError, SolverError

INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast", "discrete")
WARNINGS = tuple(mujoco.mjtWarning(i).name for i in range(mujoco.mjtWarning.mjNWARNING))


def _check_mesh(points: np.ndarray, tets: np.ndarray, fixed_nodes: np.ndarray):
    points = np.asarray(points, dtype=float)
    tets = np.asarray(tets)
    fixed = np.unique(np.asarray(fixed_nodes, dtype=np.int64).ravel())
    if points.ndim != 2 or points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise MeshError(f"points must be a finite array of shape (n, 3), got {points.shape}")
    if tets.ndim != 2 or tets.shape[1] != 4 or len(tets) == 0 or tets.dtype.kind not in "iu":
        raise MeshError(f"tets must be integer node indices of shape (m, 4), got {tets.shape}")
    n = len(points)
    if tets.min() < 0 or tets.max() >= n:
        raise MeshError(f"tets index nodes outside [0, {n}), got [{tets.min()}, {tets.max()}]")
    if len(fixed) and (fixed[0] < 0 or fixed[-1] >= n):
        raise MeshError(f"fixed_nodes must lie in [0, {n}), got [{fixed[0]}, {fixed[-1]}]")
    unused = np.setdiff1d(np.arange(n), tets)
    if len(unused):
        raise MeshError(f"nodes {unused[:5].tolist()} belong to no tet (they would be massless)")
    return points, tets.astype(np.int64), fixed


def _lumped_masses(points: np.ndarray, tets: np.ndarray, density: float) -> np.ndarray:
    """Row-sum lumped P1 masses [kg], shape (n,): a quarter of each cell's mass per corner."""
    a, b, c, d = (points[tets[:, k]] for k in range(4))
    volume = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0
    degenerate = np.abs(volume) <= 1e-12 * np.abs(volume).max()
    if np.any(degenerate):
        raise MeshError(f"tets {np.flatnonzero(degenerate)[:5].tolist()} have zero volume")
    mass = np.zeros(len(points))
    np.add.at(mass, tets.ravel(), np.repeat(density * np.abs(volume) / 4.0, 4))
    return mass


def flex_xml(
    points: np.ndarray,
    tets: np.ndarray,
    young: float,
    poisson: float,
    density: float,
    dt: float,
    fixed_nodes: np.ndarray,
    integrator: str = "discrete",
    damping: float = 0.0,
    solver: str = "Newton",
) -> str:
    """The MJCF text of a pinned 3D flex on exactly this mesh.

    Args:
        points: node positions in the world [m], shape (n, 3).
        tets: node indices of each tetrahedron, shape (m, 4).
        young: Young's modulus E [Pa].
        poisson: Poisson's ratio nu, in [0, 0.5).
        density: mass density [kg/m^3].
        dt: MuJoCo timestep [s].
        fixed_nodes: indices of nodes held fixed in the world, shape (k,).
        integrator: MuJoCo ``<option integrator=...>``.
        damping: Rayleigh stiffness-proportional damping of ``<elasticity damping=...>`` [s].
        solver: MuJoCo ``<option solver=...>``.

    Returns:
        MJCF text. Flex vertex i is mesh node i; free node i is body ``node{i}``.
    """
    points, tets, fixed = _check_mesh(points, tets, fixed_nodes)
    if not young > 0 or not density > 0:
        raise MaterialError(f"young and density must be > 0, got {young} and {density}")
    if not 0.0 <= poisson < 0.5:
        raise MaterialError(f"poisson must be in [0, 0.5), got {poisson}")
    if not damping >= 0:
        raise MaterialError(f"damping must be >= 0 [s], got {damping}")
    if not dt > 0:
        raise SolverError(f"dt must be > 0, got {dt}")
    if integrator not in INTEGRATORS:
        raise SolverError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    mass = _lumped_masses(points, tets, density)
    is_fixed = np.zeros(len(points), bool)
    is_fixed[fixed] = True
    # Point masses on slides: rotational inertia only has to be positive (a cube of the cell size).
    edge = np.cbrt(6.0 * (mass.sum() / density) / len(tets))
    bodies, owners, vertices = [], [], []
    for i, (p, m) in enumerate(zip(points, mass, strict=True)):
        if is_fixed[i]:
            owners.append("world")
            vertices.append(f"{p[0]:.17g} {p[1]:.17g} {p[2]:.17g}")
            continue
        inertia = m * edge**2 / 6.0
        bodies.append(
            f'<body name="node{i}" pos="{p[0]:.17g} {p[1]:.17g} {p[2]:.17g}">'
            f'<inertial pos="0 0 0" mass="{m:.17g}" diaginertia="{inertia:.9g} {inertia:.9g} '
            f'{inertia:.9g}"/><joint type="slide" axis="1 0 0"/>'
            '<joint type="slide" axis="0 1 0"/><joint type="slide" axis="0 0 1"/></body>'
        )
        owners.append(f"node{i}")
        vertices.append("0 0 0")
    elements = " ".join(map(str, tets.ravel()))
    return (
        '<mujoco model="flex_bench">\n'
        f'  <option timestep="{dt:.17g}" integrator="{integrator}" solver="{solver}"/>\n'
        "  <worldbody>\n    " + "\n    ".join(bodies) + "\n  </worldbody>\n"
        "  <deformable>\n"
        f'    <flex name="soft" dim="3" radius="0" body="{" ".join(owners)}"\n'
        f'          vertex="{" ".join(vertices)}"\n'
        f'          element="{elements}">\n'
        f'      <elasticity young="{young:.17g}" poisson="{poisson:.17g}" '
        f'damping="{damping:.17g}"/>\n'
        '      <contact contype="0" conaffinity="0" selfcollide="none"/>\n'
        "    </flex>\n  </deformable>\n</mujoco>\n"
    )


@contextlib.contextmanager
def captured_mujoco_warnings() -> Iterator[list[str]]:
    """Collect MuJoCo's warning texts instead of printing them and writing MUJOCO_LOG.TXT.

    The handler is process-wide (mju_user_warning); the previous one is restored on exit.
    """
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


def flex_step_time(
    points: np.ndarray,
    tets: np.ndarray,
    young: float,
    poisson: float,
    density: float,
    dt: float,
    fixed_nodes: np.ndarray,
    n_steps: int,
    integrator: str = "discrete",
    damping: float = 0.0,
    solver: str = "Newton",
) -> dict:
    """Step MuJoCo's flex on this mesh (fixed nodes pinned, under gravity) and time it.

    Args: as :func:`flex_xml`, plus ``n_steps``, the number of ``mj_step`` calls (>= 1).

    Returns:
        A dict with ``seconds_per_step`` (wall time of the stepping loop / n_steps, Python call
        overhead of a few microseconds included), ``stable`` (no MuJoCo warning, no automatic
        reset and finite vertex positions at the end), ``finite``, ``warnings`` (count of each
        ``mjtWarning`` name in ``mjData.warning`` at the end, e.g. ``{"mjWARN_BADQACC": 1,
        ...}``; it stays at 1 however often MuJoCo resets, since each reset clears it),
        ``resets`` (automatic resets after the first step, counted as steps after which
        ``mjData.time`` went back), ``first_warning_step`` (index of the step that raised the
        first warning, or None), ``max_displacement`` [m] of any vertex from its rest
        position at the end, ``messages`` (MuJoCo's warning
        texts, compile-time ones included), ``error`` (text of a MuJoCo engine error that
        stopped the run, else None), and the sizes ``n_nodes``, ``n_tets``, ``nv``.
        An engine error (e.g. flex elasticity under ``implicitfast``) is reported, not raised.
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise SolverError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    xml = flex_xml(
        points, tets, young, poisson, density, dt, fixed_nodes, integrator, damping, solver
    )
    result: dict = {
        "integrator": integrator,
        "n_nodes": len(points),
        "n_tets": len(tets),
        "n_steps": int(n_steps),
        "error": None,
        "first_warning_step": None,
    }
    with captured_mujoco_warnings() as messages:
        try:
            model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as error:  # the compiler runs mj_forward: engine errors surface here
            if "engine error" not in str(error):
                raise
            result.update(
                seconds_per_step=float("nan"),
                steps_done=0,
                finite=False,
                stable=False,
                warnings=dict.fromkeys(WARNINGS, 0),
                max_displacement=float("nan"),
                messages=list(messages),
                error=str(error),
                nv=None,
            )
            return result
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        rest = data.flexvert_xpos.copy()
        result["nv"] = model.nv
        steps_done = resets = 0
        start = time.perf_counter()
        try:
            for step in range(int(n_steps)):
                before = data.time
                mujoco.mj_step(model, data)
                steps_done = step + 1
                # An automatic reset (mj_resetData inside mj_step) sends time back to ~dt; the
                # warning counter cannot count resets, as mj_resetData clears it each time.
                resets += data.time < before + 0.5 * dt
                if result["first_warning_step"] is None and data.warning.number.any():
                    result["first_warning_step"] = step
        except mujoco.FatalError as error:
            result["error"] = str(error)
        elapsed = time.perf_counter() - start
    positions = data.flexvert_xpos
    finite = bool(np.all(np.isfinite(positions)))
    counts = {name: int(n) for name, n in zip(WARNINGS, data.warning.number, strict=True)}
    result.update(
        seconds_per_step=elapsed / max(steps_done, 1),
        steps_done=steps_done,
        resets=int(resets),
        finite=finite,
        stable=finite and not resets and not any(counts.values()) and result["error"] is None,
        warnings=counts,
        max_displacement=float(np.abs(positions - rest).max()) if finite else float("inf"),
        messages=list(messages),
    )
    return result


def _box_case(counts: tuple[int, int, int], size: float = 0.1):
    mesh = box((size, size, size), counts)
    points, tets = np.asarray(mesh.points), np.asarray(mesh.cells)
    bottom = np.flatnonzero(points[:, 2] <= points[:, 2].min() + 1e-12)
    return points, tets, bottom


def flex_badqacc_case(n_steps: int = 2000) -> dict:
    """Explicit Euler on flex elasticity at dt = 1 ms: the claim that it resets (BADQACC).

    The mesh is a 0.1 m cube of 6 x 6 x 6 nodes (Kuhn split, 750 tets), bottom face pinned,
    E = 1e4 Pa, nu = 0.3, rho = 1000 kg/m^3, under gravity, for ``n_steps`` steps, run as:

    - ``"euler_undamped"``: Euler, Rayleigh damping 0;
    - ``"euler_damped"``: Euler, Rayleigh damping 0.01 s;
    - ``"discrete_damped"``: the discrete integrator, damping 0.01 s, for contrast.

    Returns:
        ``{case name: flex_step_time(...) result}``.
    """
    points, tets, bottom = _box_case((6, 6, 6))
    cases = {
        "euler_undamped": ("Euler", 0.0),
        "euler_damped": ("Euler", 0.01),
        "discrete_damped": ("discrete", 0.01),
    }
    return {
        name: flex_step_time(
            points, tets, 1e4, 0.3, 1000.0, 1e-3, bottom, n_steps, integrator, damping
        )
        for name, (integrator, damping) in cases.items()
    }


def food_box_timing(n_steps: int = 200, integrator: str = "discrete", damping: float = 0.0) -> dict:
    """Cost per step of MuJoCo's flex on a food-sized soft body.

    A 0.1 m cube of 10 x 10 x 10 nodes (4374 tets), E = 1e5 Pa, nu = 0.3, rho = 1000 kg/m^3,
    dt = 1 ms, bottom face pinned, under gravity.
    """
    points, tets, bottom = _box_case((10, 10, 10))
    return flex_step_time(
        points, tets, 1e5, 0.3, 1000.0, 1e-3, bottom, n_steps, integrator, damping
    )
