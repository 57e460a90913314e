"""Table 2.1 regenerated with evidence (issue 10)."""

import json

import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import fourtank_design
from hdmpc.benchmarks.properties import (
    OPTIMAL_GAP_M3H,
    PUBLISHED_TABLE_2_1,
    measure_properties,
    properties_markdown,
)
from hdmpc.controllers import CONTROLLERS

DESIGN = fourtank_design(FourTankParams(), 5.0)
ROWS = [n for n, c in CONTROLLERS.items() if c.dynamic_coupling]
"""The four-tank's rows: the schemes that run on a plant coupled through its dynamics."""


@pytest.fixture(scope="module")
def default_run():
    from hdmpc.benchmarks.fourtank import run_benchmark
    return run_benchmark(ROWS).runs


@pytest.fixture(scope="module")
def rows(default_run):
    return {n: measure_properties(default_run[n], DESIGN)
            for n in ("centralized-regulation", "decentralized", "serial", "bargaining-game")}


def test_model_held_is_measured(rows):
    assert rows["centralized-regulation"].model_states == 4
    assert rows["decentralized"].model_states == 2 and rows["serial"].model_states == 2
    assert rows["decentralized"].cells()[0] == "local (2 of 4 states)"


def test_optimality_is_the_measured_gap_to_the_centralized_mpc(rows):
    assert rows["centralized-regulation"].gap_m3h == 0.0
    assert rows["serial"].gap_m3h <= OPTIMAL_GAP_M3H  # iterates to the centralized optimum
    assert rows["decentralized"].gap_m3h > 0.1  # ignores the coupling
    assert rows["serial"].cells()[1].startswith("optimal")
    assert rows["decentralized"].cells()[1].startswith("suboptimal")


def test_constraints_and_optimisation_class(rows):
    for p in rows.values():
        assert p.max_level_violation_m <= 0.01 and p.spills == 0
    assert rows["centralized-regulation"].commands_outside_limits is None  # its loop is in Rust
    assert rows["decentralized"].commands_outside_limits == 0
    assert rows["bargaining-game"].optimisation == "NLP + QP"
    assert rows["serial"].optimisation == "QP"


def test_markdown_and_json_carry_ours_beside_the_published(rows):
    md = properties_markdown(list(rows.values()))
    assert md.count("\n| ") == 1 + len(rows) and "| bargaining-game |" in md and "/ NLP |" in md
    doc = rows["bargaining-game"].to_json_dict()
    assert doc["published"]["optimisation"] == PUBLISHED_TABLE_2_1["bargaining-game"][4] == "NLP"
    assert doc["ours"]["optimisation"] == "NLP + QP"
    assert json.loads(json.dumps(doc)) == doc


def test_cli_prints_and_writes_table_2_1(tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "centralized-regulation,decentralized",
                   "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "Table 2.1" in proc.stdout and "local (2 of 4 states)" in proc.stdout
    doc = json.loads((tmp_path / "results.json").read_text())
    assert set(doc["table_2_1"]) == {"centralized-regulation", "decentralized"}
    assert (tmp_path / "properties.md").read_text().startswith("# Table 2.1")


@pytest.mark.parametrize("name", ROWS)
def test_every_row_keeps_its_levels_and_comes_to_rest(default_run, name):
    """Issue 10's properties per row: levels within the limits ± 1 cm, no spill, mean |Δq| over
    the last 1000 s of every phase ≤ 0.02 m³/h."""
    from hdmpc.metrics import input_activity

    run = default_run[name]
    assert run.max_level_violation_m() <= 0.01 and run.spills() == 0
    assert input_activity(run.t, run.q, run.s) <= 0.02


def test_decentralized_settles_first_and_costs_more(default_run):
    dec, reg = default_run["decentralized"], default_run["centralized-regulation"]
    assert dec.t_s <= reg.t_s and dec.J > reg.J
