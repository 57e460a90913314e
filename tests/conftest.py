import os
import subprocess
import sys

import pytest
from hypothesis import settings

# The suite's draws are fixed (derandomized): the README's test command and CI pass or fail on
# the same examples, on any machine. New draws come from HYPOTHESIS_PROFILE=explore, which is
# how draws such as test_disturbance's (2914, 3, True) were found: a find is pinned with
# @example once fixed.
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True)
settings.register_profile("explore", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """The tests' on-disk cache (tracking sets) is their own, shared with the CLI subprocesses."""
    old = os.environ.get("HDMPC_CACHE_DIR")
    os.environ["HDMPC_CACHE_DIR"] = str(tmp_path_factory.mktemp("hdmpc-cache"))
    yield
    if old is None:
        del os.environ["HDMPC_CACHE_DIR"]
    else:
        os.environ["HDMPC_CACHE_DIR"] = old


@pytest.fixture
def run_cli():
    """Runs `python -m hdmpc ARGS...` in a subprocess, as a user would."""

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "hdmpc", *args], capture_output=True, text=True,
                              timeout=300)

    return run
