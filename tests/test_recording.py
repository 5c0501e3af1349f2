"""Recording: rerun round-trips through .rrd files; the null backend; layering."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rerun.chunk import RrdReader

from softmj.recording import GeomShape, NullRecorder, Recorder, RecordingError, readback
from softmj.recording.base import (
    contacts_path,
    geom_path,
    grasp_path,
    plot_path,
    soft_path,
    stress_colors,
)
from softmj.recording.rerun_backend import RerunRecorder

REPO = Path(__file__).resolve().parents[1]
N_STEPS = 10
DT = 0.01
BODY = "soft cube"  # a space: exercises entity-path escaping
TRIANGLES = np.array([[0, 1, 2], [1, 3, 2], [0, 2, 4]])
REST = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=np.float64) * 0.1
STRESS_RANGE = (0.0, 1e4)
FINGER_SIZE = np.array([0.01, 0.03, 0.0])


def positions(k: int) -> np.ndarray:
    """Vertex positions at step k [m]: a drift plus a wobble, not exactly float32."""
    wobble = np.sin(np.arange(REST.size).reshape(REST.shape) + k) * 1e-3
    return REST + np.array([0.01, 0.0, -0.002]) * k + wobble


def stress(k: int) -> np.ndarray:
    return np.linspace(-1e3, 1.2e4, len(REST)) * (k + 1) / N_STEPS


def scalar_values(k: int) -> dict[str, float]:
    return {"energy/kinetic total": 0.5 * (0.1 * k) ** 2, "force": float(np.cos(k)) / 3.0}


def finger_pose(k: int) -> tuple[np.ndarray, np.ndarray]:
    angle = 0.1 * k
    quat_wxyz = np.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])
    return np.array([0.0, 0.02 * k, 0.1]), quat_wxyz


def record_steps(rec: Recorder, n_steps: int) -> None:
    rec.soft_topology(BODY, TRIANGLES, REST)
    rec.geoms(
        [
            GeomShape(name="floor", kind="plane", size=np.array([0.0, 0.0, 1.0]), rgba=np.ones(4)),
            GeomShape(name="finger", kind="capsule", size=FINGER_SIZE, rgba=np.array([1, 0, 0, 1])),
        ]
    )
    for k in range(n_steps):
        rec.set_time(k, k * DT)
        rec.soft_frame(BODY, positions(k), stress(k), STRESS_RANGE)
        finger_pos, finger_quat = finger_pose(k)
        rec.geom_poses(
            ["floor", "finger"],
            np.stack([np.zeros(3), finger_pos]),
            np.stack([np.array([1.0, 0, 0, 0]), finger_quat]),
        )
        rec.contacts(BODY, positions(k)[:2], np.full((2, 3), 0.5 * k), scale=0.01)
        rec.grasp(BODY, positions(k)[3:4], np.array([[0.0, 0.0, -1.0]]))
        rec.scalars(scalar_values(k))


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    # flush_every=3 splits the buffered columns into several sends.
    with RerunRecorder(path, flush_every=3) as rec:
        record_steps(rec, N_STEPS)
    return path


def test_entity_paths(recording: Path) -> None:
    paths = readback.entity_paths(recording)
    expected = {
        "world",
        soft_path(BODY),
        geom_path("floor"),
        geom_path("finger"),
        f"{contacts_path(BODY)}/points",
        f"{contacts_path(BODY)}/forces",
        f"{grasp_path(BODY)}/points",
        f"{grasp_path(BODY)}/forces",
        plot_path("energy/kinetic total"),
        plot_path("force"),
    }
    assert expected <= set(paths), sorted(expected - set(paths))
    assert soft_path(BODY) == "world/soft/soft\\ cube"
    assert plot_path("energy/kinetic total") == "plots/energy/kinetic\\ total"


def test_scalar_series_equal_values_sent(recording: Path) -> None:
    store = readback.load(recording)
    for name in scalar_values(0):
        steps, values = readback.scalar_series(store, name)
        np.testing.assert_array_equal(steps, np.arange(N_STEPS))
        assert values.dtype == np.float64
        np.testing.assert_array_equal(values, [scalar_values(k)[name] for k in range(N_STEPS)])
        times, values_t = readback.scalar_series(store, name, timeline="sim_time")
        # sim_time is stored as integer nanoseconds, rounded.
        np.testing.assert_array_equal(
            np.rint(times * 1e9).astype(np.int64), np.rint(np.arange(N_STEPS) * DT * 1e9)
        )
        np.testing.assert_array_equal(values_t, values)


def test_soft_positions_and_colours_equal_values_sent(recording: Path) -> None:
    store = readback.load(recording)
    last = readback.last_positions(store, BODY)
    assert last.dtype == np.float32
    np.testing.assert_array_equal(last, positions(N_STEPS - 1).astype(np.float32))
    steps, rows = readback.component_rows(store, soft_path(BODY), "Mesh3D:vertex_positions")
    # The rest shape is the first temporal row (at step 0), then one row per step.
    np.testing.assert_array_equal(steps, [0, *range(N_STEPS)])
    np.testing.assert_array_equal(rows[0], REST.astype(np.float32))
    for k in range(N_STEPS):
        np.testing.assert_array_equal(rows[k + 1], positions(k).astype(np.float32))
    _, colours = readback.component_rows(store, soft_path(BODY), "Mesh3D:vertex_colors")
    for k in range(N_STEPS):
        np.testing.assert_array_equal(
            colours[k], stress_colors(stress(k), STRESS_RANGE, packed=True)
        )
    triangles = readback.static_value(store, soft_path(BODY), "Mesh3D:triangle_indices")
    np.testing.assert_array_equal(triangles, TRIANGLES)


def test_geoms_use_mujoco_conventions(recording: Path) -> None:
    store = readback.load(recording)
    finger = geom_path("finger")
    radius, half_length = FINGER_SIZE[:2]
    np.testing.assert_array_equal(
        readback.static_value(store, finger, "Capsules3D:lengths"), np.float32([2 * half_length])
    )
    np.testing.assert_array_equal(
        readback.static_value(store, finger, "Capsules3D:translations"),
        np.float32([[0, 0, -half_length]]),
    )
    steps, translations = readback.component_rows(store, finger, "Transform3D:translation")
    _, quaternions = readback.component_rows(store, finger, "Transform3D:quaternion")
    np.testing.assert_array_equal(steps, np.arange(N_STEPS))
    for k in range(N_STEPS):
        position, quat_wxyz = finger_pose(k)
        np.testing.assert_array_equal(translations[k], position[None].astype(np.float32))
        np.testing.assert_array_equal(
            quaternions[k], quat_wxyz[None, [1, 2, 3, 0]].astype(np.float32)
        )


def test_contacts_are_points_and_scaled_arrows(recording: Path) -> None:
    store = readback.load(recording)
    k = N_STEPS - 1
    _, vectors = readback.component_rows(store, f"{contacts_path(BODY)}/forces", "Arrows3D:vectors")
    np.testing.assert_array_equal(
        vectors[-1], np.full((2, 3), np.float32(0.5 * k) * np.float32(0.01))
    )
    _, points = readback.component_rows(
        store, f"{contacts_path(BODY)}/points", "Points3D:positions"
    )
    np.testing.assert_array_equal(points[-1], positions(k)[:2].astype(np.float32))


def test_blueprint_is_sent_unless_disabled(recording: Path, tmp_path: Path) -> None:
    assert len(RrdReader(recording).blueprints()) == 1
    with RerunRecorder(tmp_path / "plain.rrd", blueprint=False) as rec:
        rec.scalars({"x": 1.0})
    assert RrdReader(tmp_path / "plain.rrd").blueprints() == []


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_interrupted_recording_is_complete_up_to_the_error(
    tmp_path: Path, error: type[BaseException]
) -> None:
    path = tmp_path / "interrupted.rrd"
    with pytest.raises(error), RerunRecorder(path) as rec:
        record_steps(rec, 5)
        raise error("stop")
    RrdReader(path).store()  # a footer was written: the file is complete, not truncated
    np.testing.assert_array_equal(
        readback.last_positions(path, BODY), positions(4).astype(np.float32)
    )
    steps, values = readback.scalar_series(path, "force")
    np.testing.assert_array_equal(steps, np.arange(5))
    np.testing.assert_array_equal(values, [scalar_values(k)["force"] for k in range(5)])


def test_process_exit_without_close_still_writes_buffered_data(tmp_path: Path) -> None:
    path = tmp_path / "no_close.rrd"
    script = f"""
        from softmj.recording.rerun_backend import RerunRecorder
        rec = RerunRecorder({str(path)!r})
        for k in range(4):
            rec.set_time(k, 0.5 * k)
            rec.scalars({{"x": k / 7}})
    """
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-c", textwrap.dedent(script)], check=True, env=env)
    RrdReader(path).store()
    steps, values = readback.scalar_series(path, "x")
    np.testing.assert_array_equal(steps, np.arange(4))
    np.testing.assert_array_equal(values, np.arange(4) / 7)


def test_close_is_idempotent_and_later_calls_are_refused(tmp_path: Path) -> None:
    rec = RerunRecorder(tmp_path / "closed.rrd")
    rec.close()
    rec.close()
    with pytest.raises(RecordingError, match="is closed"):
        rec.scalars({"x": 1.0})


def test_unknown_names_list_the_valid_ones(tmp_path: Path) -> None:
    with RerunRecorder(tmp_path / "names.rrd") as rec:
        record_steps(rec, 1)
        with pytest.raises(RecordingError, match=r"unknown soft body 'ghost'.*\['soft cube'\]"):
            rec.soft_frame("ghost", REST, np.zeros(len(REST)), STRESS_RANGE)
        with pytest.raises(
            RecordingError, match=r"unknown geoms \['hand'\].*\['finger', 'floor'\]"
        ):
            rec.geom_poses(["hand"], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))
        with pytest.raises(RecordingError, match=r"must have shape \(5, 3\), got \(4, 3\)"):
            rec.soft_frame(BODY, REST[:4], np.zeros(4), STRESS_RANGE)


def test_missing_series_lists_the_recorded_ones(recording: Path) -> None:
    with pytest.raises(RecordingError, match=r"no scalar series 'plots/nope'.*plots/force"):
        readback.scalar_series(recording, "nope")


def test_null_recorder_satisfies_the_protocol() -> None:
    rec = NullRecorder()
    assert isinstance(rec, Recorder)
    with rec:
        record_steps(rec, 2)
    rec.close()


def test_rerun_recorder_satisfies_the_protocol(tmp_path: Path) -> None:
    with RerunRecorder(tmp_path / "p.rrd") as rec:
        assert isinstance(rec, Recorder)


def test_stress_colormap_ends_clipping_and_nan() -> None:
    s = np.array([-5.0, 0.0, 10.0, 50.0, np.nan])
    rgba = stress_colors(s, (0.0, 10.0))
    assert rgba.dtype == np.uint8 and rgba.shape == (5, 4)
    np.testing.assert_array_equal(rgba[0], rgba[1])  # clipped below
    np.testing.assert_array_equal(rgba[2], rgba[3])  # clipped above
    np.testing.assert_array_equal(rgba[1], [68, 1, 84, 255])  # viridis ends
    np.testing.assert_array_equal(rgba[2], [253, 231, 37, 255])
    np.testing.assert_array_equal(rgba[4], [128, 128, 128, 255])
    packed = stress_colors(s, (0.0, 10.0), packed=True)
    np.testing.assert_array_equal(
        packed, (rgba.astype(np.uint32) << np.uint32([24, 16, 8, 0])).sum(axis=1)
    )
    with pytest.raises(RecordingError, match="low <= high"):
        stress_colors(s, (1.0, 0.0))


def test_geom_shape_validates() -> None:
    with pytest.raises(RecordingError, match="kind must be one of .* got 'cone'"):
        GeomShape(name="g", kind="cone", size=np.ones(3), rgba=np.ones(4))
    with pytest.raises(RecordingError, match="needs vertices and faces"):
        GeomShape(name="g", kind="mesh", size=np.ones(3), rgba=np.ones(4))
    with pytest.raises(RecordingError, match=r"size must have shape \(3\), got \(2,\)"):
        GeomShape(name="g", kind="box", size=np.ones(2), rgba=np.ones(4))
    size = np.ones(3)
    shape = GeomShape(name="g", kind="box", size=size, rgba=np.ones(4))
    size[0] = 7.0
    assert shape.size[0] == 1.0 and not shape.size.flags.writeable


def test_importing_base_does_not_import_rerun() -> None:
    code = (
        "import sys, softmj.recording.base, softmj.recording; "
        "bad = [m for m in ('rerun', 'mujoco') if m in sys.modules]; "
        "assert not bad, bad"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
