"""CI runs the suite against the built wheel from outside the source tree (`.ci/run` sets
HDMPC_TEST_INSTALLED=1): there the package and its compiled core must come from site-packages,
with the files a wheel has to carry."""

from __future__ import annotations

import os
import shutil
import sysconfig
from pathlib import Path

import pytest

import hdmpc
from hdmpc import _core

pytestmark = pytest.mark.skipif(not os.environ.get("HDMPC_TEST_INSTALLED"),
                                reason="only where the suite runs against the installed wheel")


def installed_roots() -> set[Path]:
    paths = sysconfig.get_paths()
    return {Path(paths["purelib"]).resolve(), Path(paths["platlib"]).resolve()}


def test_the_package_is_the_installed_one() -> None:
    package = Path(hdmpc.__file__).resolve().parent
    assert package.parent in installed_roots(), f"hdmpc imported from {package}, not site-packages"
    assert Path(_core.__file__).resolve().parent == package


def test_the_wheel_carries_the_typing_files_and_the_command() -> None:
    package = Path(hdmpc.__file__).resolve().parent
    for name in ("py.typed", "_core.pyi", "controllers/__init__.py", "benchmarks/__init__.py"):
        assert (package / name).is_file(), f"{name} missing from the installed package"
    command = shutil.which("hdmpc", path=sysconfig.get_paths()["scripts"])
    assert command, "the wheel installed no `hdmpc` command into the environment's scripts"
