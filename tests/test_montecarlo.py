"""Noisy, mismatched Monte-Carlo runs of the four-tank benchmark."""

import json

import numpy as np
import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import MonteCarlo, run_controller, run_montecarlo

NAMES = ("centralized-regulation", "decentralized")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"noise_m": -1e-3}, "noise_m"),
        ({"mismatch": 1.0}, "mismatch"),
        ({"mismatch": -0.1}, "mismatch"),
        ({"seeds": ()}, "seeds"),
        ({"seeds": (0, -1)}, "seeds"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MonteCarlo(**kwargs)


def test_a_seed_fixes_the_plant_and_the_noise():
    mc, p = MonteCarlo(noise_m=0.005, mismatch=0.05), FourTankParams()
    plant_a, noise_a = mc.draw(3, p, 2000)
    plant_b, noise_b = mc.draw(3, p, 2000)
    assert plant_a == plant_b and np.array_equal(noise_a, noise_b)
    plant_c, _ = mc.draw(4, p, 2000)
    assert plant_c != plant_a
    ratio = np.array([*plant_a.outlet_m2, *plant_a.gamma]) / np.array([*p.outlet_m2, *p.gamma])
    assert ((ratio >= 0.95) & (ratio <= 1.05)).all() and np.ptp(ratio) > 0
    assert plant_a.area_m2 == p.area_m2 and plant_a.h_max_m == p.h_max_m
    assert noise_a.std() == pytest.approx(0.005, rel=0.05) and abs(noise_a.mean()) < 5e-4
    assert MonteCarlo().draw(0, p, 10) == (p, None)


@pytest.mark.parametrize("name", NAMES)
def test_zero_noise_on_the_nominal_plant_is_the_nominal_run(name):
    """Both loops (the regulator's in Rust, the others' in Python) add the noise the same way."""
    nominal = run_controller(name)
    zero = run_controller(name, noise_m=np.zeros((2400, 4)), plant_params=FourTankParams())
    assert zero.J == nominal.J


def test_noise_changes_the_run_and_a_wrong_shape_is_refused():
    rng = np.random.default_rng(1)
    noisy = run_controller("decentralized", noise_m=rng.normal(0, 0.005, (2400, 4)))
    assert noisy.J != run_controller("decentralized").J
    with pytest.raises(ValueError, match="noise_m"):
        run_controller("decentralized", noise_m=np.zeros((10, 4)))


def test_processes_give_the_numbers_of_one_process():
    mc = MonteCarlo(noise_m=0.005, mismatch=0.05, seeds=(0, 1))
    one = run_montecarlo(NAMES, mc, jobs=1).to_json_dict()
    two = run_montecarlo(NAMES, mc, jobs=2).to_json_dict()
    assert one == two
    row = one["controllers"]["decentralized"]
    assert row["seeds"] == [0, 1] and len(row["J_runs"]) == 2
    assert row["J_mean"] == pytest.approx(np.mean(row["J_runs"]))
    assert row["J_std"] == pytest.approx(np.std(row["J_runs"], ddof=1))
    for index in ("J_t", "t_s"):
        assert len(row[f"{index}_runs"]) == 2 and f"{index}_mean" in row and f"{index}_std" in row


def test_cli_montecarlo_writes_stats_and_the_box_plot(tmp_path, run_cli):
    args = ("fourtank", "--controllers", ",".join(NAMES), "--noise", "0.005", "--mismatch", "0.05",
            "--seeds", "2", "--jobs", "2")
    first = run_cli(*args, "--out", str(tmp_path / "a"))
    assert first.returncode == 0, first.stderr
    assert "±" in first.stdout and "runs" in first.stderr
    assert (tmp_path / "a" / "montecarlo.png").stat().st_size > 10_000
    again = run_cli(*args, "--out", str(tmp_path / "b"), "--no-plots")
    assert again.returncode == 0, again.stderr
    docs = [json.loads((tmp_path / d / "results.json").read_text()) for d in ("a", "b")]
    assert docs[0]["controllers"] == docs[1]["controllers"]
    assert docs[0]["montecarlo"] == {"noise_m": 0.005, "mismatch": 0.05, "seeds": [0, 1],
                                     "message_loss": 0.0, "outages": []}
    assert not (tmp_path / "b" / "montecarlo.png").exists()


def test_cli_one_seed(tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "decentralized", "--seed", "3", "--jobs", "1",
                   "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    row = json.loads((tmp_path / "results.json").read_text())["controllers"]["decentralized"]
    assert row["seeds"] == [3] and row["J_std"] == 0.0
    # No noise and no mismatch: the nominal run.
    assert row["J_runs"] == [run_controller("decentralized").J]
