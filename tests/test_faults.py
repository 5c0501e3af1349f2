"""Faults of a run: a dt off the MuJoCo timestep, bad output paths, signals, write failures and
a hard kill. Signals (at start-up, mid-run, inside a contact solve and inside the soft step),
the kill, a read-only folder and a disk that fills (64 KiB tmpfs mounts: root only, else
skipped) and a folder deleted under the run go to `softmj run` in a subprocess; the rest runs
in-process.

Every fault must end in a clear message or a summary with the reason, and a recording rerun
can read (up to the last flush after a kill -9).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from softmj import cli, runner
from softmj.recording import readback, rerun_backend
from softmj.scene import assemble, build, load_scene
from softmj.scene.build import Scene

REPO = Path(__file__).resolve().parents[1]
PUSH_2D = REPO / "examples" / "scenes" / "push_2d.toml"

#: A small co-simulated scene: the finger presses a coarse block 2 mm within 1 s, then holds
#: (every step from about t = 0.4 s solves a contact); cut with --duration.
TINY = """
name = "tiny_push"
[solver]
dt = DT
duration = 30.0
[effects]
gravity = true
[mujoco]
model = "pusher_planar.xml"
[[mujoco.contacts]]
body = "block"
geoms = ["finger_tip", "table"]
[[bodies]]
name = "block"
density = 1100.0
thickness = 0.02
mesh = { generator = "rectangle", width = 0.06, height = 0.03, nx = 7, ny = 4, origin = [-0.03, 0] }
material = { preset = "ThreeElement", E = 7e4, c1 = 5.0, c2 = 1e5, nu = 0.45 }
[[scenario]]
duration = 1.0
targets = { act_z = 0.036 }
interp = "smooth"
[logging]
every = 10
"""
DEFORMATION = "deformation/block/max_displacement"


def tiny(tmp_path: Path, dt: str = "1e-3", extra: str = "") -> Path:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY.replace("DT", dt) + extra)
    return path


# One time step rule ---------------------------------------------------------------------------


def test_a_dt_override_that_changes_the_mujoco_steps_is_refused_before_the_run(tmp_path, capsys):
    out = tmp_path / "out.json"
    argv = ["run", str(PUSH_2D), "--dt", "0.2", "--json", str(out), "--quiet"]
    assert cli.main(argv) == cli.EXIT_INVALID
    err = capsys.readouterr().err
    assert "solver.dt: dt = 0.2 s is 200 steps of the MuJoCo model's timestep 0.001 s" in err
    assert "but substeps = 1; valid dt with 1 substeps: 0.001 s" in err
    assert not out.exists()  # nothing ran
    argv = ["run", str(PUSH_2D), "--dt", "0.0015", "--quiet"]
    assert cli.main(argv) == cli.EXIT_INVALID
    assert "nearest valid dt: 0.001 s (1 MuJoCo steps) or 0.002 s" in capsys.readouterr().err


def test_a_whole_multiple_of_the_timestep_runs_with_the_models_own_timestep(tmp_path):
    spec = load_scene(tiny(tmp_path, dt="2e-3")).with_overrides(duration=0.02)
    scene = build(spec, assemble(spec, record=False))
    assert scene.cosim.substeps == 2 and scene.cosim.mujoco.model.opt.timestep == 1e-3
    summary = runner.execute(scene)
    assert summary["status"] == "ok" and summary["steps"] == 10
    assert scene.cosim.mujoco.data.time == pytest.approx(0.02)


def fast_withdrawal(tmp_path: Path, dt: str) -> Path:
    """The tiny scene with the finger pulled up 0.16 m in 0.3 s (about 0.8 m/s at most)."""
    text = TINY.replace("act_z = 0.036", "act_z = 0.2").replace("duration = 1.0", "duration = 0.3")
    path = tmp_path / "fast.toml"
    path.write_text(text.replace("DT", dt))
    return path


def test_a_geom_faster_than_the_mesh_is_a_named_warning(tmp_path, capsys):
    out = tmp_path / "fast.json"
    argv = ["run", str(fast_withdrawal(tmp_path, "1e-2")), "--json", str(out), "--quiet"]
    assert cli.main([*argv, "--duration", "0.3"]) == 0
    summary = json.loads(out.read_text())
    assert summary["status"] == "warning"
    (warning,) = summary["warnings"]
    assert warning.startswith("FastGeomWarning: geom 'finger_tip' moved ")
    assert "more than 0.5 x the smallest element edge of body 'block' (10 mm)" in warning
    assert f"softmj: warning: {warning}" in capsys.readouterr().err
    argv = ["run", str(fast_withdrawal(tmp_path, "1e-3")), "--json", str(out), "--quiet"]
    assert cli.main([*argv, "--duration", "0.3"]) == 0
    assert json.loads(out.read_text())["warnings"] == []


def test_the_push_example_moves_its_finger_slowly_enough(tmp_path):
    spec = load_scene(PUSH_2D).with_overrides(duration=1.2)  # settle and press
    assert runner.run(spec, progress=False)["warnings"] == []


# Output paths ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flag", "target", "message"),
    [
        ("--json", ".", "is a directory, not a file"),
        ("--rrd", "missing/run.rrd", "does not exist"),
        ("--rrd", "a_file/run.rrd", "is not a folder"),
        ("--json", "/proc/softmj-summary.json", "cannot create a file in '/proc'"),
    ],
)
def test_an_output_path_that_cannot_be_written_is_refused_before_the_run(
    tmp_path, capsys, monkeypatch, flag, target, message
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("")
    steps = []
    monkeypatch.setattr(Scene, "step", lambda self: steps.append(1))
    argv = ["run", str(tiny(tmp_path)), flag, target, "--quiet"]
    assert cli.main(argv) == cli.EXIT_INVALID
    err = capsys.readouterr().err
    named = str((tmp_path / target).absolute()) if not target.startswith("/") else target
    assert f"softmj: error: {flag} {named!r}" in err and message in err
    assert steps == []


def test_a_bad_logging_path_names_the_scene_key(tmp_path, capsys):
    scene = tiny(tmp_path, extra=f'path = "{tmp_path}"\n')  # under [logging], a folder
    assert cli.main(["run", str(scene), "--quiet"]) == cli.EXIT_INVALID
    err = capsys.readouterr().err
    assert f"{scene}: logging.path {str(tmp_path)!r} is a directory, not a file" in err


def test_a_device_that_fails_every_write_is_reported_before_the_run(monkeypatch, capsys):
    """/dev/full: the OS refuses the recording's first write (ENOSPC)."""
    if not os.access("/dev", os.W_OK):
        pytest.skip("needs a writable /dev to get past the folder check")
    monkeypatch.setattr(rerun_backend.rr, "unregister_shutdown", lambda: None)
    argv = ["run", str(PUSH_2D), "--rrd", "/dev/full", "--duration", "0.01", "--quiet"]
    assert cli.main(argv) == cli.EXIT_INVALID
    err = capsys.readouterr().err
    assert "cannot write the recording '/dev/full'" in err and "No space left" in err


# Write failures mid-run -----------------------------------------------------------------------


def test_a_vanished_output_folder_fails_the_run_and_the_summary_goes_to_stdout(
    tmp_path, capsys, monkeypatch
):
    folder = tmp_path / "out"
    folder.mkdir()
    step = Scene.step

    def step_then_remove(self: Scene) -> None:
        step(self)
        if self.step_index == 100:
            shutil.rmtree(folder)

    monkeypatch.setattr(Scene, "step", step_then_remove)
    rrd, out = folder / "run.rrd", folder / "run.json"
    argv = ["run", str(tiny(tmp_path)), "--duration", "2", "--rrd", str(rrd), "--json", str(out)]
    assert cli.main([*argv, "--quiet"]) == cli.EXIT_FAILED
    stdout = capsys.readouterr().out
    summary, end = json.JSONDecoder().raw_decode(stdout)
    assert summary["status"] == "failed" and summary["recording"] is None
    assert summary["steps"] == 500  # found at the first flush after the removal (0.5 s)
    assert (
        f"RecordingError: the recording {str(rrd)!r} was removed during the run"
        in (summary["reason"])
    )
    assert f"could not write the summary to {str(out)!r}" in summary["reason"]
    assert "recording:" not in stdout[end:]  # the report does not claim a recording


def test_a_failed_write_mid_run_fails_the_run_and_keeps_the_summary(tmp_path, monkeypatch):
    """An injected disk-full error from rerun's writer, as its flush reports one."""
    flushes, unregistered = [], []
    flush = rerun_backend.rr.RecordingStream.flush

    def failing_flush(self, **kwargs) -> None:
        flushes.append(self)
        if len(flushes) == 2:
            raise RuntimeError("Failed to write: No space left on device (os error 28)")
        flush(self, **kwargs)

    monkeypatch.setattr(rerun_backend.rr.RecordingStream, "flush", failing_flush)
    monkeypatch.setattr(rerun_backend.rr, "unregister_shutdown", lambda: unregistered.append(1))
    spec = load_scene(tiny(tmp_path)).with_overrides(duration=2.0)
    rrd, out = tmp_path / "run.rrd", tmp_path / "run.json"
    summary = runner.run(spec, rrd=rrd, json_path=out, progress=False)
    assert summary == json.loads(out.read_text())
    assert summary["status"] == "failed" and summary["steps"] == 1000
    assert "No space left on device" in summary["reason"] and summary["recording"] is None
    assert len(flushes) == 2 and unregistered == [1]  # the dead writer is never touched again
    flush(flushes[-1])  # the injection left rerun's writer alive: let it finish its writes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no footer: the recorder gave the stream up
        steps, _ = readback.scalar_series(rrd, DEFORMATION)
    assert steps[-1] >= 490  # what the first flush wrote is there


# Signals --------------------------------------------------------------------------------------


def test_a_signal_stops_the_run_after_the_step_and_the_handlers_come_back(tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    spec = load_scene(tiny(tmp_path)).with_overrides(duration=1.0)

    def terminate(scene: Scene) -> None:
        if scene.step_index == 7:
            os.kill(os.getpid(), signal.SIGTERM)

    summary = runner.run(spec, rrd=tmp_path / "t.rrd", progress=False, observe=terminate)
    assert summary["reason"] == "interrupted (SIGTERM) at step 7" and summary["steps"] == 7
    assert signal.getsignal(signal.SIGTERM) is before
    steps, _ = readback.scalar_series(tmp_path / "t.rrd", DEFORMATION)
    assert steps[-1] == 7


def complete_series(rrd: Path) -> np.ndarray:
    """The steps of the deformation series of a recording that must have its footer (rerun
    warns when it reads a file without one, as after a hard kill)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        steps, _ = readback.scalar_series(rrd, DEFORMATION)
    return steps


def softmj_run(argv: list[str], prelude: str = "") -> subprocess.Popen:
    """`softmj ARGV` in a fresh interpreter of this tree (after `prelude`), as the command
    runs it (`softmj.cli.entry`), stderr piped."""
    code = f"import sys\n{prelude}\nfrom softmj import cli\nsys.argv[1:] = {argv!r}\ncli.entry()\n"
    env = dict(os.environ, PYTHONPATH=str(REPO), OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(process: subprocess.Popen, text: str, timeout: float = 300.0) -> str:
    """Read the process's stderr until a line holds `text`; that line. The timeout only
    bounds a hung run: the tiny scene had not reached 5 simulated seconds after 60 s on a
    2-core machine running four other jobs."""
    deadline = time.monotonic() + timeout
    assert process.stderr is not None
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if text in line:
            return line
        if not line and process.poll() is not None:
            break
    process.kill()
    pytest.fail(f"no line with {text!r} from the run")


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_at_start_up_stops_before_the_first_step(tmp_path, name, code):
    """The signal arrives while the scene is being built (kernels loaded, model compiled)."""
    rrd, out = tmp_path / "s.rrd", tmp_path / "s.json"
    prelude = (
        "import os, signal\nfrom softmj import runner\nbuild = runner.build\n"
        f"def signalled(*a):\n    os.kill(os.getpid(), signal.{name})\n    return build(*a)\n"
        "runner.build = signalled"
    )
    argv = ["run", str(tiny(tmp_path)), "--rrd", str(rrd), "--json", str(out), "--quiet"]
    process = softmj_run(argv, prelude)
    _, err = process.communicate(timeout=60)
    assert process.returncode == code, err
    summary = json.loads(out.read_text())
    assert summary["status"] == "failed" and summary["steps"] == 0
    assert summary["reason"] == f"interrupted ({name}) at step 0"
    assert complete_series(rrd).tolist() == [0]


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_mid_run_in_contact_stops_after_the_step(tmp_path, name, code):
    rrd, out = tmp_path / "m.rrd", tmp_path / "m.json"
    argv = ["run", str(tiny(tmp_path)), "--duration", "10", "--rrd", str(rrd), "--json", str(out)]
    process = softmj_run(argv)
    wait_for(process, "step 1000/10000")  # t = 1 s: the finger is pressing
    process.send_signal(getattr(signal, name))
    stdout, err = process.communicate(timeout=60)
    assert process.returncode == code, err
    assert "Traceback" not in err
    summary = json.loads(out.read_text())
    n = summary["steps"]
    assert 1000 <= n < 10000
    assert summary["reason"] == f"interrupted ({name}) at step {n}"
    assert f"reason: interrupted ({name}) at step {n}" in stdout
    assert complete_series(rrd)[-1] == n  # the last state reached


def test_a_hard_kill_loses_at_most_the_last_flush_interval(tmp_path):
    rrd = tmp_path / "k.rrd"
    argv = ["run", str(tiny(tmp_path)), "--duration", "10", "--rrd", str(rrd)]
    process = softmj_run(argv)
    line = wait_for(process, "step 5000/10000")
    process.kill()
    process.communicate(timeout=30)
    assert "t = 5.000 s" in line
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # killed: the file has no footer
        times, _ = readback.scalar_series(rrd, DEFORMATION, timeline="sim_time")
        mesh_times, _ = readback.component_rows(
            rrd, "world/soft/block", "Mesh3D:vertex_positions", timeline="sim_time"
        )
    assert times[-1] >= 5.0 - runner.FLUSH_SECONDS - 1e-9
    assert mesh_times[-1] >= 5.0 - runner.FLUSH_SECONDS - 1e-9


# Signals inside a step, in subprocesses ------------------------------------------------------

#: Where the signal is sent from: the contact solve of a step in contact (t >= 0.5 s: the
#: finger presses), and the soft step itself (between MuJoCo and the FE solve).
INSIDE = {
    "contact solve": ("softmj.core.contact", "ContactSolver", "solve", "args[1].t0"),
    "soft step": ("softmj.core.simulation", "Simulation", "step", "args[0].state.t"),
}


def signal_inside(where: str, name: str) -> str:
    """A prelude that sends signal `name` once, from inside `where` at the first call with
    t >= 0.5 s, and prints that time to stderr."""
    module, cls, method, time_of = INSIDE[where]
    return (
        f"import os, signal\nimport {module} as target\n"
        f"real = target.{cls}.{method}\nsent = []\n"
        "def wrapped(*args, **kwargs):\n"
        f"    t = {time_of}\n"
        "    if t >= 0.5 and not sent:\n"
        "        sent.append(t)\n"
        f"        os.kill(os.getpid(), signal.{name})\n"
        "        print(f'signalled at t = {t:.6f}', file=sys.stderr, flush=True)\n"
        "    return real(*args, **kwargs)\n"
        f"target.{cls}.{method} = wrapped"
    )


@pytest.mark.parametrize("where", list(INSIDE))
@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_inside_a_step_stops_the_run_after_that_step(tmp_path, where, name, code):
    """The signal arrives inside the contact solve (or the soft step) of the step from
    t = 0.5 s: that step finishes, the run stops after it (step 501) with the reason, the
    summary and a complete recording whose last state is that step's."""
    rrd, out = tmp_path / "i.rrd", tmp_path / "i.json"
    argv = ["run", str(tiny(tmp_path)), "--duration", "2", "--rrd", str(rrd), "--json", str(out)]
    process = softmj_run([*argv, "--quiet"], signal_inside(where, name))
    _, err = process.communicate(timeout=120)
    assert process.returncode == code, err
    assert "signalled at t = 0.500000" in err and "Traceback" not in err
    summary = json.loads(out.read_text())
    assert summary["status"] == "failed" and summary["steps"] == 501
    assert summary["reason"] == f"interrupted ({name}) at step 501"
    assert complete_series(rrd)[-1] == 501


# Output folders that cannot be written, in subprocesses --------------------------------------


@pytest.fixture
def tmpfs(tmp_path):
    """Mount a 64 KiB tmpfs on a fresh folder (options appended), unmounted afterwards;
    skipped where mounting is not allowed (it needs root)."""
    mounted = []

    def mount(name: str, options: str = "") -> Path:
        folder = tmp_path / name
        folder.mkdir()
        flags = "size=64k" + (f",{options}" if options else "")
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", flags, "tmpfs", str(folder)], capture_output=True
        )
        if done.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
        mounted.append(folder)
        return folder

    yield mount
    for folder in mounted:
        subprocess.run(["umount", str(folder)], check=True)


def test_a_read_only_output_folder_is_refused_before_the_run(tmp_path, tmpfs):
    """A folder no one can write (a read-only mount: root ignores file modes) is refused by
    name with exit code 2, and nothing runs."""
    folder = tmpfs("readonly", "ro")
    out = tmp_path / "r.json"
    argv = ["run", str(tiny(tmp_path)), "--rrd", str(folder / "r.rrd"), "--json", str(out)]
    process = softmj_run([*argv, "--quiet"])
    _, err = process.communicate(timeout=120)
    assert process.returncode == 2, err
    assert f"--rrd {str(folder / 'r.rrd')!r}: cannot create a file in {str(folder)!r}" in err
    assert "Read-only file system" in err and not out.exists()


def test_a_disk_that_fills_mid_run_fails_the_run_and_keeps_the_summary(tmp_path, tmpfs):
    """The recording on a 64 KiB disk fills it within the first 0.5 s: the run fails at that
    flush, exit code 1, the summary reaches its own disk with the reason and no recording
    claimed (the truncated file is not one rerun reads)."""
    folder = tmpfs("small")
    rrd, out = folder / "f.rrd", tmp_path / "f.json"
    argv = ["run", str(tiny(tmp_path)), "--duration", "10", "--rrd", str(rrd), "--json", str(out)]
    process = softmj_run([*argv, "--quiet"])
    _, err = process.communicate(timeout=120)
    assert process.returncode == 1, err
    summary = json.loads(out.read_text())
    assert summary["status"] == "failed" and summary["recording"] is None
    assert summary["reason"].startswith(f"RecordingError: writing the recording {str(rrd)!r}")
    assert 0 < summary["steps"] < 10000 and summary["steps"] % 500 == 0  # at a flush
    assert rrd.stat().st_size == 64 * 1024


def test_an_output_folder_deleted_under_a_running_process_fails_it(tmp_path):
    """The folder of both outputs removed while `softmj run` presses: the run fails at the
    next flush, exit code 1, the summary on standard output with both reasons."""
    folder = tmp_path / "out"
    folder.mkdir()
    rrd, out = folder / "d.rrd", folder / "d.json"
    argv = ["run", str(tiny(tmp_path)), "--duration", "10", "--rrd", str(rrd), "--json", str(out)]
    process = softmj_run(argv)
    wait_for(process, "step 1000/10000")
    shutil.rmtree(folder)
    stdout, err = process.communicate(timeout=120)
    assert process.returncode == 1, err
    summary, _ = json.JSONDecoder().raw_decode(stdout)
    assert summary["status"] == "failed" and 1000 <= summary["steps"] < 10000
    assert f"the recording {str(rrd)!r} was removed during the run" in summary["reason"]
    assert f"could not write the summary to {str(out)!r}" in summary["reason"]
