"""Sweeps as Ray tasks (`engines.RayEngine`): the same numbers as the local engine, a killed
worker's run re-run once and named when lost again, timeouts, and the command line on a running
Ray instance. Skipped without Ray (`pip install ".[ray]"`; `.ci/run` installs it)."""

import json
import os
import socket
import time
from dataclasses import replace

import numpy as np
import pytest

from hdmpc import FourTankParams
from hdmpc.benchmarks.fourtank import FourTankExperiment, MonteCarlo, run_controller, run_montecarlo
from hdmpc.benchmarks.scale import RingExperiment, run_ring, run_scale
from hdmpc.controllers import CONTROLLERS
from hdmpc.engines import LocalPool, LostRunsError, RayEngine

ray = pytest.importorskip("ray")

NAMES = ("decentralized", "serial")
SHORT = FourTankExperiment(n_samples=360, schedule=((0.0, 0.65, 0.65), (600.0, 0.30, 0.30),
                                                    (1200.0, 0.50, 0.75)), index_window_s=(300.0, 1800.0))
"""Three phases in 1800 s: two set-point changes inside the index window."""
MC = MonteCarlo(noise_m=0.005, mismatch=0.05, seeds=(0, 1), message_loss=0.1)


@pytest.fixture(scope="module")
def session():
    """One local Ray instance of 2 CPUs for the module; engines made meanwhile leave it running."""
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


def _run_tasks():
    """run_controller's arguments for every controller and seed of MC on SHORT."""
    params = FourTankParams()
    tasks = []
    for name in NAMES:
        for seed in MC.seeds:
            plant, noise = MC.draw(seed, params, SHORT.n_samples)
            tasks.append((name, SHORT, params, CONTROLLERS[name].default_tuning(5), None, 20, plant, noise,
                          MC.faults(seed)))
    return tasks


def test_ray_gives_the_local_numbers_and_inputs(session):
    tasks = _run_tasks()
    local = LocalPool(1).map_runs(run_controller, tasks)
    done = []
    with RayEngine(workers=2) as engine:
        remote = engine.map_runs(run_controller, tasks, on_done=done.append)
        info = engine.info()
    assert len(done) == len(tasks)
    for a, b in zip(local, remote):
        assert (a.name, a.report.messages_lost) == (b.name, b.report.messages_lost)
        assert a.report.messages_lost > 0 or a.name == "decentralized"  # it sends none
        for key in ("J", "J_t", "t_s"):
            assert getattr(b, key) == pytest.approx(getattr(a, key), rel=1e-9, abs=0.0)
        assert b.report.floats == pytest.approx(a.report.floats, rel=1e-9, abs=0.0)
        assert b.report.transmissions == pytest.approx(a.report.transmissions, rel=1e-9, abs=0.0)
        np.testing.assert_array_equal(b.q, a.q)
    assert info.name == "ray" and info.workers == 2 and info.address == session
    assert info.worker_pids and os.getpid() not in info.worker_pids
    assert ray.is_initialized()  # the engine did not start this session, so it left it running


def test_a_montecarlo_sweep_on_ray_is_the_local_one(session):
    local = run_montecarlo(NAMES, MC, SHORT, horizon=5, max_iterations=20).to_json_dict()
    with RayEngine() as engine:
        assert engine.workers == 2  # the cluster's CPUs
        remote = run_montecarlo(NAMES, MC, SHORT, horizon=5, max_iterations=20, engine=engine)
    for name in NAMES:
        a, b = local["controllers"][name], remote.row(name)
        assert b["seeds"] == a["seeds"] == [0, 1]
        for key in ("J_runs", "J_t_runs", "t_s_runs"):
            assert b[key] == pytest.approx(a[key], rel=1e-9, abs=0.0)
        assert b["messages_lost"] == a["messages_lost"]


def test_scale_runs_each_ring_in_a_fresh_ray_worker(session):
    experiment = RingExperiment(samples=8)
    with RayEngine(workers=1) as engine:
        result = run_scale([2, 3], ["centralized-regulation"], experiment, engine=engine)
        pids = engine.info().worker_pids
    assert len(pids) == 2  # one worker process per run (max_calls=1), as the local pool's spawn
    for run in result.runs:
        local = run_ring("centralized-regulation", replace(experiment, units=run.units))
        assert abs(run.J - local.J) <= 1e-9 * abs(local.J)


def test_a_killed_worker_is_re_run_once_then_named(session, tmp_path):
    marker = tmp_path / "died-once"

    def dies_first_time(path):
        if not os.path.exists(path):
            open(path, "w").close()
            os._exit(1)  # the worker process dies mid-run
        return os.getpid()

    def dies_on(x):
        if x == 2:
            os._exit(1)
        return x

    with RayEngine(workers=2) as engine:
        assert engine.map_runs(dies_first_time, [(str(marker),)], labels=["flaky"]) != [None]
        lost = r"run lost on Ray \(WorkerCrashedError.*: serial seed 2;"
        with pytest.raises(LostRunsError, match=lost) as caught:
            engine.map_runs(dies_on, [(1,), (2,), (3,)], labels=[f"serial seed {s}" for s in (1, 2, 3)])
    assert caught.value.labels == ["serial seed 2"]


def test_a_run_past_its_timeout_is_cancelled_and_named(session):
    late = r"unfinished after 0.5 s: slow; 0 of 2 runs had finished"
    with RayEngine(workers=1, run_timeout_s=0.5) as engine, \
            pytest.raises(LostRunsError, match=late) as caught:
        engine.map_runs(time.sleep, [(60.0,), (60.0,)], labels=["slow", "queued"])
    assert caught.value.labels == ["slow"]  # one worker: the second run was never submitted


def test_a_run_that_raises_keeps_its_exception(session):
    with RayEngine(workers=1) as engine, pytest.raises(ValueError, match="name: expected one of"):
        engine.map_runs(run_controller, [("no-such-scheme",)])


def test_cli_joins_the_running_instance_and_records_the_backend(session, tmp_path, run_cli):
    proc = run_cli("faults", "--loss", "0.2", "--controllers", "decentralized", "--seeds", "2",
                   "--backend", "ray", "--ray-address", session, "--workers", "2", "--out", str(tmp_path),
                   "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert "as Ray tasks, 2 at a time" in proc.stderr and "2/2" in proc.stderr  # the progress bar
    doc = json.loads((tmp_path / "results.json").read_text())
    backend = doc["backend"]
    assert (backend["name"], backend["workers"], backend["address"]) == ("ray", 2, session)
    assert 1 <= len(backend["worker_pids"]) <= 2
    assert ray.is_initialized() and ray.cluster_resources()["CPU"] == 2  # the CLI left it running


def test_cli_without_an_address_starts_its_own_instance(session, tmp_path, run_cli):
    proc = run_cli("fourtank", "--controllers", "decentralized", "--noise", "0.005", "--seeds", "2",
                   "--backend", "ray", "--workers", "1", "--out", str(tmp_path), "--no-plots")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["backend"]["name"] == "ray" and doc["backend"]["workers"] == 1
    assert doc["backend"]["address"] != session and len(doc["backend"]["worker_pids"]) == 1
    local = run_montecarlo(["decentralized"], MonteCarlo(noise_m=0.005, seeds=(0, 1))).row("decentralized")
    assert doc["controllers"]["decentralized"]["J_runs"] == pytest.approx(local["J_runs"], rel=1e-9, abs=0.0)


def test_cli_with_an_unreachable_address_exits_2_at_once(tmp_path, run_cli):
    with socket.socket() as free:  # a port nobody listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    address = f"127.0.0.1:{port}"
    proc = run_cli("faults", "--backend", "ray", "--ray-address", address, "--out", str(tmp_path))
    assert proc.returncode == 2
    reason = "(Connection refused)"
    assert proc.stderr == f"hdmpc: --backend ray: no Ray cluster reachable at {address} {reason}\n"
