"""Runs on a local process pool and on a Dask cluster give the Results of a sequential job, and nothing finished
is lost when a worker dies, when the job is killed or when it is interrupted: a re-run resumes."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from rs_ocp import Result, workers
from rs_ocp.runs import Run, execute_runs
from rs_ocp.studies import compare, samples_study

ROOT = Path(__file__).resolve().parents[1]
# the compare of these tests: 1 classical run and 5 seeds of RDDP with fixed noise (150 iterations each)
# 8 runs: after a signal on the second saved run, the pool has at most its workers and its call queue (one
# more) in hand, so some runs are never started however the cores are shared (6 raced under load)
RUNS = 8
COMPARE = dict(problem_name="pendulum-friction", seeds=RUNS - 1, params={"horizon": 60},
               variants=("none", "fixed"))


def assert_same(a: Result, b: Result) -> None:
    """The same solve: trajectories, costs, counts and every iteration's record (its clock time aside)."""
    np.testing.assert_array_equal(a.xs, b.xs)
    np.testing.assert_array_equal(a.us, b.us)
    assert (a.cost, a.status, a.iterations, a.dynamics_evals, a.seed) == (b.cost, b.status, b.iterations,
                                                                          b.dynamics_evals, b.seed)
    assert [dataclasses.replace(r, time=0.0) for r in a.history] == [dataclasses.replace(r, time=0.0)
                                                                       for r in b.history]


def saved_runs(folder: Path) -> dict[str, Result]:
    return {str(p.parent.relative_to(folder)): Result.load(p.parent) for p in sorted(folder.rglob("result.json"))}


def tables_without_wall_times(folder: Path) -> list[dict]:
    rows = json.loads((folder / "summary.json").read_text())
    return [{k: v for k, v in row.items() if k != "median_wall_time"} for row in rows]


@pytest.fixture(scope="module")
def sequential(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sequential")
    compare(out=out, log=lambda line: None, workers=1, **COMPARE)
    return out


def assert_same_as_sequential(folder: Path, sequential: Path) -> None:
    expected, got = saved_runs(sequential), saved_runs(folder)
    assert sorted(got) == sorted(expected) and len(got) == RUNS
    for key in expected:
        assert_same(got[key], expected[key])


def test_a_compare_on_two_processes_equals_the_sequential_one(tmp_path, sequential):
    lines = []
    compare(out=tmp_path, log=lines.append, workers=2, **COMPARE)
    assert sum(": solved" in line for line in lines) == RUNS
    assert tables_without_wall_times(tmp_path) == tables_without_wall_times(sequential)
    assert (tmp_path / "summary.md").read_text().splitlines()[:3] == \
        (sequential / "summary.md").read_text().splitlines()[:3]
    assert_same_as_sequential(tmp_path, sequential)


def test_ipopt_runs_on_two_processes_equal_the_sequential_ones(tmp_path):
    def jobs(root):
        return [(Run.of("pendulum-friction", "ipopt-adaptive", seed, {"horizon": 40}, method="ipopt", max_iter=12),
                 root / f"seed{seed}") for seed in range(3)]

    one = execute_runs(jobs(tmp_path / "one"), log=lambda line: None)
    two = execute_runs(jobs(tmp_path / "two"), workers=2, log=lambda line: None)
    for a, b in zip(one, two):
        assert a.iterations > 1
        assert_same(a, b)


def _start(script: str) -> subprocess.Popen:
    """A Python process of its own process group (as a terminal's job), SIGINT raising KeyboardInterrupt."""
    code = "import signal; signal.signal(signal.SIGINT, signal.default_int_handler)\n" + script
    return subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, start_new_session=True, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _start_compare_cli(out: Path, workers: int) -> subprocess.Popen:
    """`rs-ocp compare` of COMPARE's runs into ``out`` on ``workers`` processes, started as by _start."""
    argv = ["compare", "pendulum-friction", "--param", "horizon=60", "--seeds", str(RUNS - 1), "--variants",
            "none,fixed",
            "--workers", str(workers), "--out", str(out)]
    return _start(f"import sys\nfrom rs_ocp.cli import main\nsys.exit(main({argv!r}))")


def _wait_for_saved_runs(folder: Path, count: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.time() + timeout
    while len(list(folder.rglob("result.json"))) < count:
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.02)


def test_a_parallel_job_killed_with_sigkill_resumes_to_the_sequential_results(tmp_path, sequential):
    proc = _start(f"from rs_ocp.studies import compare\ncompare(out={str(tmp_path)!r}, workers=2, log=print, "
                  f"**{COMPARE!r})")
    _wait_for_saved_runs(tmp_path, 2, proc)
    os.killpg(proc.pid, signal.SIGKILL)   # the job and its workers
    proc.communicate()
    kept = len(list(tmp_path.rglob("result.json")))
    assert 2 <= kept < RUNS
    lines = []
    compare(out=tmp_path, log=lines.append, workers=2, resume=True, **COMPARE)
    assert sum(": loaded" in line for line in lines) == kept
    assert sum(": solved" in line for line in lines) == RUNS - kept
    assert_same_as_sequential(tmp_path, sequential)


def test_ctrl_c_stops_the_workers_runs_keeps_them_as_stopped_and_a_re_run_resumes(tmp_path, sequential):
    proc = _start_compare_cli(tmp_path, workers=2)
    _wait_for_saved_runs(tmp_path, 2, proc)
    os.killpg(proc.pid, signal.SIGINT)    # a Ctrl-C in the terminal reaches the job and its workers
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted (Ctrl-C)" in err and "Traceback" not in err
    saved = saved_runs(tmp_path)
    stopped = [r for r in saved.values() if r.extra.get("interrupted")]
    assert len(saved) < RUNS and stopped and all(r.status == "stopped" and r.iterations < 150 for r in stopped)
    lines = []
    compare(out=tmp_path, log=lines.append, workers=2, resume=True, **COMPARE)
    assert sum(": loaded" in line for line in lines) == len(saved) - len(stopped)
    assert_same_as_sequential(tmp_path, sequential)


def _stat(pid: int | str) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state, parent pid, ...); [] for a process gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return []


def _children(pid: int) -> list[int]:
    """The pids of the processes whose parent is ``pid`` (Linux /proc)."""
    return [int(d.name) for d in Path("/proc").glob("[0-9]*") if _stat(d.name)[1:2] == [str(pid)]]


def _alive(pid: int) -> bool:
    return _stat(pid)[:1] not in ([], ["Z"])


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process table from /proc")
def test_sigterm_to_a_pool_job_ends_its_workers_keeps_the_finished_runs_and_a_re_run_resumes(tmp_path, sequential):
    proc = _start_compare_cli(tmp_path, workers=2)
    _wait_for_saved_runs(tmp_path, 2, proc)
    workers = _children(proc.pid)
    assert len(workers) >= 2
    os.kill(proc.pid, signal.SIGTERM)    # the job's process only, as `kill` or a scheduler sends it
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    deadline = time.time() + 10.0
    while any(_alive(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in workers), "a worker outlived the job"
    saved = saved_runs(tmp_path)
    assert 2 <= len(saved) < RUNS and not any(r.extra.get("interrupted") for r in saved.values())
    lines = []
    compare(out=tmp_path, log=lines.append, workers=2, resume=True, **COMPARE)
    assert sum(": loaded" in line for line in lines) == len(saved)
    assert_same_as_sequential(tmp_path, sequential)


def test_sigterm_to_a_job_in_one_process_saves_its_run_as_stopped(tmp_path):
    proc = _start_compare_cli(tmp_path, workers=1)
    _wait_for_saved_runs(tmp_path, 2, proc)
    os.kill(proc.pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "interrupted (SIGTERM)" in err and "Traceback" not in err
    stopped = [r for r in saved_runs(tmp_path).values() if r.extra.get("interrupted")]
    assert len(stopped) == 1 and stopped[0].status == "stopped" and stopped[0].extra["interrupted"] == "SIGTERM"
    assert "interrupted by SIGTERM" in stopped[0].message and stopped[0].iterations < 150


@dataclasses.dataclass(frozen=True)
class DyingRun(Run):
    """A run whose worker process is killed (SIGKILL) the first ``deaths`` times it starts; the starts are
    counted in files under ``marker``. With ``others`` > 0 it dies only once that many results are saved under
    ``saved`` (at most 60 s later), so that which runs finish before the pool breaks does not depend on how
    fast the other worker starts."""

    marker: str = ""
    deaths: int = 1
    saved: str = ""
    others: int = 0

    def execute(self) -> Result:
        started = len(list(Path(self.marker).glob("start*")))
        if started < self.deaths:
            deadline = time.monotonic() + 60.0
            while len(list(Path(self.saved).rglob("result.json"))) < self.others and time.monotonic() < deadline:
                time.sleep(0.05)
            (Path(self.marker) / f"start{started}").touch()
            os.kill(os.getpid(), signal.SIGKILL)
        return super().execute()


def small_jobs(root: Path, dying_seed: int | None = None, deaths: int = 1, marker: Path | None = None,
               others: int = 0):
    jobs = []
    for seed in range(4):
        fields = dict(samples=2, max_iter=3)
        run = Run.of("pendulum", "ddp-adaptive", seed, {"horizon": 20}, **fields)
        if seed == dying_seed:
            run = DyingRun(**{f.name: getattr(run, f.name) for f in dataclasses.fields(Run)}, marker=str(marker),
                           deaths=deaths, saved=str(root), others=others)
        jobs.append((run, root / f"seed{seed}"))
    return jobs


def test_a_worker_killed_during_a_run_is_replaced_and_the_run_re_run(tmp_path):
    (tmp_path / "marker").mkdir()
    lines = []
    got = execute_runs(small_jobs(tmp_path / "pool", 1, 1, tmp_path / "marker"), workers=2, log=lines.append)
    assert any("a worker process died" in line for line in lines)
    expected = execute_runs(small_jobs(tmp_path / "seq"), log=lambda line: None)
    for a, b in zip(got, expected):
        assert_same(a, b)
    assert len(saved_runs(tmp_path / "pool")) == 4


def test_a_run_that_always_kills_its_worker_ends_the_job_with_the_others_saved(tmp_path, monkeypatch):
    monkeypatch.setattr(workers, "MAX_POOL_RESTARTS", 1)
    (tmp_path / "marker").mkdir()
    with pytest.raises(RuntimeError, match="the process pool broke 2 times.*pendulum ddp-adaptive seed=0"):
        execute_runs(small_jobs(tmp_path / "pool", 0, 10, tmp_path / "marker", others=3), workers=2,
                     log=lambda line: None)
    assert sorted(saved_runs(tmp_path / "pool")) == ["seed1", "seed2", "seed3"]


def test_a_study_on_a_dask_cluster_started_by_dasks_own_commands_survives_a_killed_worker(tmp_path):
    import distributed   # in the test extra: a missing one fails, it is not skipped
    scheduler_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    procs = [subprocess.Popen(dask + ["scheduler", "--scheduler-file", str(scheduler_file), "--host", "127.0.0.1",
                                      "--port", "0", "--no-dashboard"], cwd=tmp_path, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.time() + 60
        while not scheduler_file.exists():
            assert time.time() < deadline and procs[0].poll() is None
            time.sleep(0.1)
        procs.append(subprocess.Popen(dask + ["worker", "--scheduler-file", str(scheduler_file), "--nworkers", "2",
                                              "--nthreads", "1", "--no-dashboard"],
                                      cwd=tmp_path, stderr=subprocess.DEVNULL))
        with distributed.Client(scheduler_file=str(scheduler_file), timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            pids = client.run(os.getpid)
            killed = []

            def kill_a_busy_worker():
                while not killed:
                    busy = [w for w, tasks in client.processing().items() if tasks and w in pids]
                    if busy:
                        os.kill(pids[busy[0]], signal.SIGKILL)
                        killed.append(pids[busy[0]])
                    time.sleep(0.05)

            killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
            killer.start()
            lines = []
            rows = samples_study(tmp_path / "dask", "pendulum-friction", sample_counts=(1, 2), seeds=2,
                                 log=lines.append, executor=client)
            killer.join(timeout=5)
        assert killed, "no worker was busy"
        assert any("[4/4]" in line for line in lines)
    finally:
        for proc in reversed(procs):
            proc.send_signal(signal.SIGINT)
        for proc in reversed(procs):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
    sequential = samples_study(tmp_path / "seq", "pendulum-friction", sample_counts=(1, 2), seeds=2,
                               log=lambda line: None)
    strip = [{k: v for k, v in row.items() if k != "median_wall_time"} for row in rows]
    assert strip == [{k: v for k, v in row.items() if k != "median_wall_time"} for row in sequential]
    expected, got = saved_runs(tmp_path / "seq" / "runs"), saved_runs(tmp_path / "dask" / "runs")
    assert sorted(got) == sorted(expected) and len(got) == 4
    for key in expected:
        assert_same(got[key], expected[key])
