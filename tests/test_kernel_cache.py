"""The compiled-kernel cache (`softmj.kernel_cache`): keyed on the source of every kernel
module and of the modules they import, so a kernel calling an edited module's kernel, or
compiled with an edited module's constant, is compiled afresh, never stale."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

from softmj import kernel_cache

CALLEE = """import numba


@numba.njit(cache=True)
def step(x):
    return x + {shift}
"""
CALLER = """import numba

from kcpkg.callee import step


@numba.njit(cache=True)
def twice(x):
    return 2.0 * step(x)
"""
INIT = """from pathlib import Path

from softmj.kernel_cache import use_keyed_cache

use_keyed_cache(Path(__file__).parent)
"""
CONSTANTS = "SHIFT = {shift}\n"
USER = """import numba

from kcpkg.constants import SHIFT


@numba.njit(cache=True)
def shifted(x):
    return x + SHIFT
"""
RUN = """from softmj.kernel_cache import notices_on_stderr

notices_on_stderr()
from kcpkg.caller import twice

print(twice(1.0))
"""


def _python(code: str, tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    """`code` in a fresh interpreter that finds the packages made in `tmp_path`, its kernels
    cached under tmp_path/cache unless `env` says otherwise."""
    environment = {**os.environ, kernel_cache.ENV_VAR: str(tmp_path / "cache"), **env}
    environment["PYTHONPATH"] = os.pathsep.join(
        [str(tmp_path), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    return subprocess.run(
        [sys.executable, "-c", code],
        env=environment,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    )


def test_an_edit_of_a_callee_module_is_seen_by_its_caller_on_the_next_run(tmp_path) -> None:
    """A two-module package keyed like softmj: after the callee's module changes, a new
    process compiles the caller afresh (numba alone would load the caller's stale code, as
    its own file did not change); an unchanged package loads from the cache, silently."""
    package = tmp_path / "kcpkg"
    package.mkdir()
    (package / "__init__.py").write_text(INIT)
    (package / "caller.py").write_text(CALLER)
    (package / "callee.py").write_text(CALLEE.format(shift="1.0"))

    first, again = _python(RUN, tmp_path), _python(RUN, tmp_path)
    (package / "callee.py").write_text(CALLEE.format(shift="2.0"))
    edited = _python(RUN, tmp_path)

    assert [first.stdout, again.stdout, edited.stdout] == ["4.0\n", "4.0\n", "6.0\n"]
    notice = "kcpkg: compiling numba kernels into "
    assert notice in first.stderr and notice in edited.stderr
    assert notice not in again.stderr
    assert len(list((tmp_path / "cache").glob("kcpkg-*"))) == 2


def test_an_edit_of_a_constant_a_kernel_imports_is_seen_on_the_next_run(tmp_path) -> None:
    """A kernel compiled with a constant of a module that defines no kernel: numba freezes
    the value into the machine code, so after that module changes a new process must
    compile the kernel afresh."""
    package = tmp_path / "kcpkg"
    package.mkdir()
    (package / "__init__.py").write_text(INIT)
    (package / "user.py").write_text(USER)
    (package / "constants.py").write_text(CONSTANTS.format(shift="1.0"))
    run = "from kcpkg.user import shifted\n\nprint(shifted(1.0))\n"

    first, again = _python(run, tmp_path), _python(run, tmp_path)
    (package / "constants.py").write_text(CONSTANTS.format(shift="5.0"))
    edited = _python(run, tmp_path)

    assert [first.stdout, again.stdout, edited.stdout] == ["2.0\n", "2.0\n", "6.0\n"]


def _copy(package: Path, to: Path) -> Path:
    shutil.copytree(package, to, ignore=shutil.ignore_patterns("__pycache__"))
    return to


def test_the_key_changes_with_any_byte_of_what_a_kernel_reads_only(tmp_path) -> None:
    """On a copy of softmj: the key is that of any other copy of the same sources; one byte
    changed in shapes.py (no kernel of its own, but its kind codes are compiled into the
    detection kernels) changes it, and back restores it; an edit of a module no kernel
    module imports (cli.py) leaves it."""
    copy = _copy(kernel_cache.PACKAGE, tmp_path / "a" / "softmj")
    key = kernel_cache.cache_key(copy)
    assert kernel_cache.cache_key(_copy(copy, tmp_path / "b" / "softmj")) == key

    sources = {p.relative_to(copy).as_posix() for p in kernel_cache.kernel_sources(copy)}
    kernels = {p.relative_to(copy).as_posix() for p in kernel_cache.kernel_modules(copy)}
    assert {"core/contact_kernels.py", "core/detection_compiled.py"} <= kernels
    assert "core/shapes.py" in sources - kernels
    assert "cli.py" not in sources

    shapes = copy / "core" / "shapes.py"
    source = shapes.read_bytes()
    shapes.write_bytes(source.replace(b"\n", b" \n", 1))
    assert kernel_cache.cache_key(copy) != key
    shapes.write_bytes(source)
    assert kernel_cache.cache_key(copy) == key

    cli = copy / "cli.py"
    cli.write_text(cli.read_text() + "\n# an edit\n")
    assert kernel_cache.cache_key(copy) == key


def test_an_unwritable_root_falls_back_to_the_temp_directory(tmp_path) -> None:
    """With $SOFTMJ_CACHE_DIR not creatable (below a file), importing softmj, even after
    numba, keys numba's cache under the temp directory."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    temp = tmp_path / "temp"
    temp.mkdir()
    shown = _python(
        "import numba\nimport softmj\nprint(numba.config.CACHE_DIR)",
        tmp_path,
        **{kernel_cache.ENV_VAR: str(blocker / "cache"), "TMPDIR": str(temp)},
    )
    directory = Path(shown.stdout.strip())
    assert directory.parent == temp / "softmj-numba"
    assert directory.name == f"softmj-{kernel_cache.cache_key(kernel_cache.PACKAGE)}"


def test_no_writable_directory_keeps_numbas_default_and_warns(
    tmp_path, monkeypatch, caplog
) -> None:
    """Neither the root nor the temp directory writable: numba's cache setting is left as
    it was, with a warning."""
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv(kernel_cache.ENV_VAR, str(blocker / "cache"))
    monkeypatch.setattr(kernel_cache.tempfile, "gettempdir", lambda: str(blocker))
    monkeypatch.setattr(numba.config, "CACHE_DIR", "as-before")
    package = tmp_path / "kcpkg"
    package.mkdir()
    with caplog.at_level(logging.WARNING, logger=kernel_cache.__name__):
        assert kernel_cache.use_keyed_cache(package) is None
    assert numba.config.CACHE_DIR == "as-before"
    assert "no writable kernel cache" in caplog.text


@pytest.mark.parametrize("xdg", ["", "xdg"])
def test_the_root_is_the_users_cache_directory_unless_set(tmp_path, monkeypatch, xdg) -> None:
    """~/.cache/softmj/numba, $XDG_CACHE_HOME for ~/.cache if set; $SOFTMJ_CACHE_DIR over both."""
    monkeypatch.delenv(kernel_cache.ENV_VAR, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / xdg) if xdg else "")
    base = tmp_path / xdg if xdg else tmp_path / "home" / ".cache"
    assert kernel_cache.cache_root() == base / "softmj" / "numba"
    monkeypatch.setenv(kernel_cache.ENV_VAR, str(tmp_path / "mine"))
    assert kernel_cache.cache_root() == tmp_path / "mine"
