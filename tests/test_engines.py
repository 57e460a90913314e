"""The sweep engines' seam without Ray: the local pool's order and failures, and the command
line's engine options (Ray's own tests: test_ray.py)."""

import os
import sys

import pytest

from hdmpc.cli import main
from hdmpc.engines import RAY_INSTALL_HINT, LocalPool, LostRunsError


@pytest.mark.parametrize(("workers", "fresh"), [(1, False), (2, False), (1, True)])
def test_results_come_in_task_order_and_progress_sees_each_run(workers, fresh):
    seen = []
    with LocalPool(workers) as engine:
        out = engine.map_runs(divmod, [(7, 2), (9, 4), (5, 5)], on_done=seen.append, fresh_process=fresh)
        info = engine.info()
    assert out == [(3, 1), (2, 1), (1, 0)] and sorted(seen) == sorted(out)
    assert info.name == "inprocess" and info.workers == workers and info.address is None
    assert (info.worker_pids == [os.getpid()]) == (workers == 1 and not fresh)


def test_a_dead_local_worker_names_the_lost_run():
    with pytest.raises(LostRunsError, match="worker process died; lost: ring M = 3") as caught:
        LocalPool(1).map_runs(os._exit, [(3,)], labels=["ring M = 3"], fresh_process=True)
    assert caught.value.labels == ["ring M = 3"]
    with pytest.raises(LostRunsError, match="run 0") as caught:
        LocalPool(2).map_runs(os._exit, [(3,)])
    assert caught.value.labels == ["run 0"]


def test_labels_must_match_the_tasks():
    with pytest.raises(ValueError, match="labels"):
        LocalPool(1).map_runs(divmod, [(1, 1)], labels=["a", "b"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fourtank", "--seeds", "2", "--workers", "0"], "--workers: expected an integer ≥ 1"),
        (["faults", "--workers", "-1"], "--workers: expected an integer ≥ 1"),
        (["scale", "--workers", "x"], "--workers: expected an integer ≥ 1"),
        (["fourtank", "--seeds", "2", "--jobs", "2", "--workers", "2"], "not allowed with argument"),
        (["fourtank", "--seeds", "2", "--ray-address", "h:1"], "--ray-address: expected with --backend ray"),
        (["fourtank", "--backend", "ray", "--workers", "3"], "--workers: expected at most 2 (each Ray actor"),
        (["faults", "--loss", "0.1", "--seeds", "1", "--controllers", "admm", "--backend", "ray", "--workers",
          "3"], "--workers: expected at most 2"),
        (["scale", "--units", "3", "--controllers", "serial", "--backend", "ray", "--workers", "4"],
         "--workers: expected at most 3"),
        (["faults", "--backend", "spark"], "invalid choice"),
    ],
)
def test_bad_engine_options_exit_2_with_one_line(argv, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as caught:
        main([*argv, "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert caught.value.code == 2 and message in err and err.count("\n") == 1


@pytest.mark.parametrize("command", [["fourtank", "--seeds", "2"], ["fourtank"], ["faults"], ["scale"],
                                     ["scale", "--units", "3", "--controllers", "admm"]])
def test_backend_ray_without_ray_says_how_to_install_it(command, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(SystemExit) as caught:
        main([*command, "--backend", "ray", "--out", str(tmp_path)])
    assert caught.value.code == 2
    assert capsys.readouterr().err == f"hdmpc: --backend ray: {RAY_INSTALL_HINT}\n"
