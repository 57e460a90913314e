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
                                     "message_loss": 0.0, "outages": [], "estimator_noise_m": None}
    assert not (tmp_path / "b" / "montecarlo.png").exists()


def test_cli_one_seed_keeps_the_outputs_of_a_run(tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "decentralized", "--seed", "3", "--jobs", "1",
                   "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    row = doc["controllers"]["decentralized"]
    assert row["seed"] == 3 and doc["seed"] == 3 and doc["montecarlo"]["seeds"] == [3]
    # No noise and no mismatch: the nominal run, with its CSV and full row.
    assert row["J"] == run_controller("decentralized").J
    assert (tmp_path / "decentralized.csv").exists() and "floats" in row and "design" in row
    assert "seed 3" in proc.stdout


def test_cli_one_noisy_seed_is_that_seeds_run_with_its_outputs(tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "centralized-regulation", "--noise", "0.005", "--mismatch",
                   "0.05", "--seed", "1", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    row = doc["controllers"]["centralized-regulation"]
    mc = MonteCarlo(noise_m=0.005, mismatch=0.05, seeds=(1,))
    expected = run_montecarlo(["centralized-regulation"], mc).row("centralized-regulation")
    assert row["seed"] == 1 and row["J"] == expected["J_runs"][0] and row["t_s"] == expected["t_s_runs"][0]
    assert doc["simulated_plant"]["gamma"] != doc["plant"]["gamma"]
    csv = np.loadtxt(tmp_path / "centralized-regulation.csv", delimiter=",", skiprows=1)
    assert csv.shape == (2400, 9)


OFFSET_FREE_CENTRALIZED = ("centralized-tracking", "centralized-regulation")


def test_estimators_tuned_to_the_declared_noise_keep_the_nominal_quality():
    """σ = 5 mm, 5 % mismatch: the estimators assume V = σ² (W_d scaled, `MpcTuning.for_sensor_noise`),
    and the offset-free centralized rows stay within 1.3× their nominal J and settle (issue 18)."""
    mc = MonteCarlo(noise_m=0.005, mismatch=0.05, seeds=(0, 1, 2))
    result = run_montecarlo(OFFSET_FREE_CENTRALIZED, mc)
    for name in OFFSET_FREE_CENTRALIZED:
        nominal = run_controller(name).J
        row = result.row(name)
        assert max(row["J_runs"]) <= 1.3 * nominal, (name, row["J_runs"], nominal)
        assert max(row["t_s_runs"]) <= 4000.0, (name, row["t_s_runs"])


def test_the_estimators_keep_the_nominal_tuning_without_noise_and_take_an_override():
    from hdmpc.controllers import MpcTuning

    base = MpcTuning()
    assert MonteCarlo(mismatch=0.05).tuning(base) == base
    noisy = MonteCarlo(noise_m=0.005).tuning(base)
    assert noisy.measurement_noise == pytest.approx(2.5e-5) and noisy.disturbance_noise == pytest.approx(4e-8)
    own = MonteCarlo(noise_m=0.005, estimator_noise_m=0.001).tuning(base)
    assert own.measurement_noise == pytest.approx(1e-6) and own.disturbance_noise == pytest.approx(1e-6)
    with pytest.raises(ValueError, match="estimator_noise_m"):
        MonteCarlo(estimator_noise_m=0.0)
