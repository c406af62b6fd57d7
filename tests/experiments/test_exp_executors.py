"""Sweeps on the local process pool and on a Dask cluster (distributed.LocalCluster, separate worker
processes, loopback only), with stand-in programs (exp_fake_team.py) whose metrics are known per seed.

Checked: both executors give the numbers the scene implies (and the same ones); a worker SIGKILLed
mid-run has its task run again and the study completes (the orphaned stand-in is stopped); a failing
run comes back with its case, seed and log folder and is listed, never dropped.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from experiments.executors import DaskExecutor, LocalExecutor, Progress, RunTask, TaskResult, run_task
from experiments.runner import Programs
from experiments.scenarios import CaseSpec, RunOptions
from experiments.study import plan_team_tasks, run_teams_study

distributed = pytest.importorskip("distributed")

FAKE = str(Path(__file__).with_name("exp_fake_team.py"))
OPTIONS = RunOptions(warmup_s=2.0, steady_s=10.0, margin_s=1.0, case_timeout_s=60.0,
                     wait_planner_ready_s=30.0)
CASES = [CaseSpec("const_vel", 3.0)]


def _programs(mode: str = "ok") -> Programs:
    return Programs(emulator=(sys.executable, FAKE, "emulator", f"--mode={mode}"),
                    daemon=(sys.executable, FAKE, "daemon"))


def _expected_min_r(seed: int) -> float:
    # exp_fake_team: aircraft 1 orbits the target at 50 + 10 seed m, 40 m up, always the closest
    return math.hypot(50.0 + 10.0 * seed, 40.0)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    cluster = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
        local_directory=str(tmp_path_factory.mktemp("dask")), silence_logs=40,
    )
    c = distributed.Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def _numbers(results: list[TaskResult]) -> dict[str, tuple[object, ...]]:
    def clean(v: float) -> float | None:
        return None if math.isnan(v) else v  # NaN == NaN for the comparison (rho of one aircraft)

    return {r.key: tuple((k, clean(v)) for k, v in sorted((r.tracking or {}).items()))
            + tuple(r.solve_times_s) for r in results}


@pytest.mark.slow
def test_local_pool_and_dask_give_the_same_numbers(tmp_path: Path, client: Any) -> None:
    sizes, seeds = (1, 2), (2,)
    summaries = {}
    numbers = {}
    for name, executor in (("local", LocalExecutor(2, tmp_path / "local")),
                           ("dask", DaskExecutor(client=client, out_dir=tmp_path / "dask",
                                                 worker_root=str(tmp_path / "workers")))):
        seen: list[str] = []
        summary, results, _ = run_teams_study(
            executor, sizes, CASES, seeds, OPTIONS, tmp_path / name, _programs(),
            on_result=lambda r, p, seen=seen: seen.append(p.line()),  # type: ignore[misc]
        )
        assert all(r.ok for r in results), [r.error for r in results]
        assert len(seen) == 2
        assert seen[-1].startswith("2/2 done, 0 running, 0 failed")
        summaries[name], numbers[name] = summary, _numbers(results)
        for r in results:
            assert r.tracking is not None
            assert r.tracking["avg_min_r_m"] == pytest.approx(_expected_min_r(r.seed), rel=1e-6)
    assert numbers["local"] == numbers["dask"]
    # --resume: every run of the local study finished, so nothing runs again and the numbers stay
    reran: list[TaskResult] = []
    _, resumed, _ = run_teams_study(LocalExecutor(1, tmp_path / "local"), sizes, CASES, seeds, OPTIONS,
                                    tmp_path / "local", _programs(), on_result=lambda r, p: reran.append(r),
                                    resume=True)
    assert reran == []
    assert _numbers(resumed) == numbers["local"]
    assert summaries["local"].by_size == summaries["dask"].by_size
    # the Dask worker's logs came back into the client's folder, at the same relative path
    key = "runs/n2/minmax/const_vel-3-seed2"
    assert (tmp_path / "dask" / key / "run.jsonl").read_bytes() == \
        (tmp_path / "workers" / key / "run.jsonl").read_bytes()
    assert (tmp_path / "local" / key / "truth.jsonl").is_file()


@pytest.mark.slow
def test_a_worker_killed_mid_run_has_its_task_retried(tmp_path: Path, client: Any) -> None:
    executor = DaskExecutor(client=client, out_dir=tmp_path / "out", worker_root=str(tmp_path / "w"))
    summary, results, _ = run_teams_study(executor, (1,), CASES, (1, 2), OPTIONS, tmp_path / "out",
                                          _programs("kill_worker_once"))
    assert all(r.ok for r in results), [r.error for r in results]
    killed = next(r for r in results if r.seed == 2)
    folder = tmp_path / "w" / killed.key
    assert (folder / "killed_worker_once").is_file()  # the first attempt did kill its worker
    assert killed.attempts == 2
    assert killed.tracking is not None
    assert killed.tracking["avg_min_r_m"] == pytest.approx(_expected_min_r(2), rel=1e-6)
    assert summary.by_size["avg_min_r_m"][1].n == 2
    # the dead attempt's orphaned stand-in emulator was stopped by the retry (stop_leftovers)
    orphan = int((folder / "orphan.pid").read_text())
    assert not _alive(orphan)
    dead_worker = int((folder / "killed_worker_once").read_text())
    assert not _alive(dead_worker)
    _wait_workers(client, 2)  # the nanny restarted the killed worker


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (not yet reaped by its parent) is dead too
    with open(f"/proc/{pid}/stat", encoding="utf-8") as f:
        return f.read().rsplit(")", 1)[1].split()[0] != "Z"


def _wait_workers(client: Any, n: int) -> None:
    deadline = time.monotonic() + 60.0
    while len(client.scheduler_info()["workers"]) < n and time.monotonic() < deadline:
        time.sleep(0.2)


@pytest.mark.slow
def test_a_failing_run_is_reported_with_case_seed_and_folder(tmp_path: Path, client: Any) -> None:
    _wait_workers(client, 2)
    executor = DaskExecutor(client=client, out_dir=tmp_path / "out", worker_root=str(tmp_path / "w"))
    summary, results, _ = run_teams_study(executor, (1,), CASES, (1, 3), OPTIONS, tmp_path / "out",
                                          _programs("fail_seed_3"))
    bad = [r for r in results if not r.ok]
    assert len(results) == 2
    assert [r.seed for r in bad] == [3]
    line = bad[0].failure_line()
    assert "const_vel-3 seed 3" in line
    assert "seed 3 always fails" in line
    assert str(tmp_path / "w" / "runs/n1/minmax/const_vel-3-seed3") in line
    assert summary.failures == (line,)
    assert summary.by_size["avg_min_r_m"][1].n_missing == 1
    # the failed run's stderr came back too
    assert "seed 3 always fails" in (tmp_path / "out" / bad[0].key / "autopilot-sim.stderr.txt").read_text()


@pytest.mark.slow
def test_run_task_in_process_never_raises(tmp_path: Path) -> None:
    task = plan_team_tasks((2,), CASES, (3,), OPTIONS, _programs("fail_seed_3"))[0]
    result = run_task(task, str(tmp_path), return_logs=True)
    assert not result.ok
    assert result.folder == str(tmp_path / task.key)
    assert "autopilot-sim.stderr.txt" in result.logs
    ok = run_task(RunTask(task.key.replace("seed3", "seed1"), task.case, 1, task.options, _programs()),
                  str(tmp_path))
    assert ok.ok
    assert ok.n_aircraft == 2
    assert ok.logs == {}
    assert Progress(total=1, slots=1).running == 1
    assert os.path.isdir(ok.folder)
