"""The README's quickstart runs as a user pastes it: each ```python block of its section, alone,
in a fresh interpreter started outside the source tree."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SECTION = "## Quickstart: your own plant"


def quickstart_blocks() -> list[str]:
    text = README.read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    section = text[start:] if end < 0 else text[start:end]
    return re.findall(r"^```python\n(.*?)^```$", section, flags=re.S | re.M)


def test_the_quickstart_has_code() -> None:
    blocks = quickstart_blocks()
    assert blocks, f"no ```python block under {SECTION!r} in README.md"
    assert all("import" in block for block in blocks)


@pytest.mark.parametrize("index", range(len(quickstart_blocks())))
def test_quickstart_block_runs(index: int, tmp_path: Path) -> None:
    code = quickstart_blocks()[index]
    # What a user's shell has: no pytest state; PYTHONPATH kept so that a source-tree run finds
    # the package it tests (a wheel-installed run has none).
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, f"block {index} failed:\n{done.stderr}"
    assert "Traceback" not in done.stderr
    check_printed(code, done.stdout)


def check_printed(code: str, stdout: str) -> None:
    """What a quickstart block prints is what its comments claim: the tracked outputs at the
    set-point it asks for, messages counted, the next inputs inside the limits it sets (each
    block checked against its own code)."""
    end = re.search(r"tracked outputs at the end: \[([^\]]*)\]", stdout)
    if end:
        wanted = re.search(r"setpoints=\[([^\]]*)\]", code)
        assert wanted, "the block prints the tracked outputs but asks for no set-point"
        np.testing.assert_allclose(np.array(end.group(1).split(), dtype=float),
                                   np.array(wanted.group(1).split(","), dtype=float), atol=1e-3)
    counts = re.search(r"([\d.]+) floats, ([\d.]+) messages per agent per sample", stdout)
    if counts:
        assert float(counts.group(1)) > 0 and float(counts.group(2)) > 0
    inputs = re.search(r"next inputs: \[([^\]]*)\]", stdout)
    if inputs:
        low = re.search(r"u_min=np\.full\(\d+, (-?[\d.]+)\)", code)
        high = re.search(r"u_max=np\.full\(\d+, (-?[\d.]+)\)", code)
        assert low and high, "the block prints inputs but sets no input limits"
        u = np.array(inputs.group(1).split(), dtype=float)
        assert np.all(u >= float(low.group(1))) and np.all(u <= float(high.group(1)))
    if "print(" in code:
        assert end or counts or inputs, f"the quickstart block printed nothing it claims:\n{stdout}"
