"""The user scripts in examples/ run as a user would run them, and print every scheme."""

import pathlib
import subprocess
import sys

import pytest

EXAMPLES = sorted((pathlib.Path(__file__).parent.parent / "examples").glob("*.py"))


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_and_prints_every_scheme(script):
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for name in ("centralized-regulation", "sd-dmpc-kf", "serial", "admm", "cooperative-game",
                 "bargaining-game"):
        assert name in done.stdout


def test_there_are_examples():
    assert len(EXAMPLES) >= 2
