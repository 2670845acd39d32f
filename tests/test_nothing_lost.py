"""The ways a user lost results, each reproduced: one owner per output folder, a folder made with other
parameters refused, run fingerprints covering what a run was asked for, summaries and figures that fail
part-way leaving the earlier files whole (a save cut short: tests/test_robustness.py), and pool workers that
end with their job."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rs_ocp import Result
from rs_ocp import result as result_module
from rs_ocp.runs import LOCK, Run, run_fingerprint
from rs_ocp.studies import compare

FACTORY = '''
import problems


def make(mass: float = 1.0, horizon: int = 20):
    """pendulum-friction whose Problem.params does not record the mass it was asked for."""
    problem = problems.make("pendulum-friction", mass=mass, horizon=horizon)
    problem.params = {"horizon": horizon}
    return problem
'''


def quick_compare(out, params, seeds=1, **kwargs):
    return compare("pendulum-friction", out, seeds, params=dict(horizon=20, **params), variants=("adaptive",),
                   resume=True, log=lambda line: None, **kwargs)


def test_a_folder_in_use_by_a_live_job_is_refused_and_a_dead_jobs_lock_taken_over(tmp_path):
    """Loss path 1: two jobs into one folder. A lock held by a live process refuses the second job by name;
    the lock of a process that has ended is taken over; the job removes its lock when it ends."""
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / LOCK).write_text(f"{owner.pid} {os.uname().nodename}")
        with pytest.raises(ValueError, match=f"in use by process {owner.pid}"):
            quick_compare(tmp_path, dict(friction=1.0))
        assert not (tmp_path / "ddp-adaptive").exists()     # nothing was written
    finally:
        owner.kill()
        owner.wait()
    rows = quick_compare(tmp_path, dict(friction=1.0))
    assert rows[0]["seeds"] == 1 and not (tmp_path / LOCK).exists()


def test_a_folder_made_with_other_parameters_is_refused_unless_overwrite(tmp_path):
    """Loss path 2: re-running compare with another --param into the same folder overwrote its runs without a
    word; it is refused, naming the parameter and both values, unless overwrite is asked for."""
    quick_compare(tmp_path, dict(friction=1.0))
    first = Result.load(tmp_path / "ddp-adaptive" / "seed0")
    with pytest.raises(ValueError, match=r"friction: 1.0 there, 2.0 now.*--overwrite"):
        quick_compare(tmp_path, dict(friction=2.0))
    assert Result.load(tmp_path / "ddp-adaptive" / "seed0").cost == first.cost     # kept
    quick_compare(tmp_path, dict(friction=2.0), overwrite=True)
    second = Result.load(tmp_path / "ddp-adaptive" / "seed0")
    assert second.cost != first.cost and second.extra["problem_params"]["friction"] == 2.0
    assert json.loads((tmp_path / "job.json").read_text())["params"]["pendulum-friction"]["friction"] == 2.0


def test_a_run_folder_that_cannot_be_written_is_refused_before_any_solve(tmp_path):
    """A file where a run's folder would go (or a folder that refuses files) was found only when that run was
    saved, after the solves before it; every run folder is now checked first, and the error names it."""
    (tmp_path / "ddp-adaptive").mkdir()
    (tmp_path / "ddp-adaptive" / "seed1").write_text("not a folder")
    with pytest.raises(ValueError, match=r"--out: .*ddp-adaptive/seed1 is a file"):
        quick_compare(tmp_path, dict(friction=1.0), seeds=2)
    assert not (tmp_path / "ddp-adaptive" / "seed0").exists()     # no run was solved


def test_the_fingerprint_covers_the_keywords_a_factory_does_not_record(tmp_path):
    """Loss path 3: a factory that does not copy a keyword into Problem.params; runs asked for other values
    had the same fingerprint, so a re-run loaded the old runs as the new ones."""
    (tmp_path / "quiet.py").write_text(FACTORY)
    a, b = (Run.of(f"{tmp_path / 'quiet.py'}:make", "ddp-adaptive", 0, dict(mass=m)) for m in (1.0, 2.0))
    pa, pb = a.make_problem(), b.make_problem()
    assert pa.params == pb.params and pa.defaults == pb.defaults    # the problems cannot tell them apart
    assert pa.true_cost(pa.initial_controls() + 3.0) != pb.true_cost(pb.initial_controls() + 3.0)   # a 1 or 2 kg bob
    assert run_fingerprint(a, pa) != run_fingerprint(b, pb)
    assert run_fingerprint(a, pa) == run_fingerprint(Run.of(f"{tmp_path / 'quiet.py'}:make", "ddp-adaptive", 0,
                                                            dict(mass=1.0)), pa)


def test_summaries_and_figures_that_fail_part_way_leave_the_old_ones_whole(tmp_path, monkeypatch):
    """Loss path 5: summary.md and the figures were written in place, so a write that failed part-way left a
    good summary empty and a good figure truncated. A failing writer now leaves both as they were."""
    quick_compare(tmp_path, dict(friction=1.0))
    before = {name: (tmp_path / name).read_bytes() for name in ("summary.md", "summary.json", "convergence.png")}
    real = result_module._write_temporary

    def failing(path, write, **kwargs):
        if path.name in before:
            def partial(f):
                f.write(b"partial")
                raise OSError(27, "File too large")
            return real(path, partial, **kwargs)
        return real(path, write, **kwargs)

    monkeypatch.setattr(result_module, "_write_temporary", failing)
    for name in ("summary.md", "convergence.png"):
        (tmp_path / name).touch()
    with pytest.raises(OSError):
        quick_compare(tmp_path, dict(friction=1.0))
    monkeypatch.undo()
    for name, content in before.items():
        assert (tmp_path / name).read_bytes() == content, name
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_pool_workers_end_with_their_job_after_a_sigkill(tmp_path):
    """Loss path 6: after kill -9 of `compare --workers 2`, the pool workers stayed alive (solving for no
    one). They now end within seconds of their job."""
    job = subprocess.Popen([sys.executable, "-m", "rs_ocp.cli", "compare", "cartpole-friction", "--variants",
                            "adaptive", "--seeds", "6", "--workers", "2", "--out", str(tmp_path / "out")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    workers = []
    deadline = time.time() + 60
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = children_running("spawn_main", job.pid)
    assert len(workers) >= 2, "the job's pool did not start"
    job.send_signal(signal.SIGKILL)
    job.wait()
    deadline = time.time() + 15
    while time.time() < deadline and any(alive(p) for p in workers):
        time.sleep(0.5)
    assert not any(alive(p) for p in workers)


def children_running(marker: str, parent: int) -> list[int]:
    """The pids of the processes whose parent is ``parent`` and whose command line holds ``marker``."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().decode(errors="replace")
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and marker in cmdline:
            out.append(int(entry.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def cli_under_a_file_size_limit(args, limit: int, cwd):
    """`rs-ocp ARGS` with every file it writes limited to ``limit`` bytes (EFBIG beyond: a full disk's
    behaviour for the writer, without filling one)."""
    import resource

    def limited():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "rs_ocp.cli", *args], capture_output=True, text=True, cwd=cwd,
                          preexec_fn=limited if limit else None, timeout=600)


QUICK = ["--param", "horizon=20"]


@pytest.mark.parametrize("limit, says", [(8_000, r"cannot write (trajectory\.npz|result\.json) in \S*out: File too "
                                                 r"large; the folder's earlier result, if any, is unchanged; this "
                                                 r"solve's result \(status \w+, true cost [\d.e+-]+\) is not saved"),
                                         (30_000, r"cannot write convergence\.png in \S*out: File too large; .*; the "
                                                  r"result is saved in \S*out")])
def test_a_full_disk_ends_a_solve_in_one_line_naming_the_folder_and_what_is_kept(tmp_path, limit, says):
    """A write refused by the system during `solve --overwrite`: exit 1, one line naming the file, the folder
    and what is kept, no traceback; where the result itself could not be written, the old one is whole."""
    solve = ["solve", "pendulum-friction", *QUICK, "--quiet", "--out", "out"]
    assert cli_under_a_file_size_limit(solve, 0, tmp_path).returncode == 0
    before = (tmp_path / "out" / "result.json").read_bytes()
    run = cli_under_a_file_size_limit(solve + ["--overwrite", "--seed", "1"], limit, tmp_path)
    assert run.returncode == 1, run.stderr
    assert "Traceback" not in run.stderr and run.stderr.count("\n") == 1, run.stderr
    assert re.search(says, run.stderr), run.stderr
    kept = Result.load(tmp_path / "out")
    assert kept.seed == (0 if "not saved" in says else 1)
    if kept.seed == 0:
        assert (tmp_path / "out" / "result.json").read_bytes() == before
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.endswith(".tmp")]


def test_a_full_disk_ends_a_compare_in_one_line_and_the_same_command_again_completes_it(tmp_path):
    """Runs that cannot be saved end the job in one line saying how many runs are kept; a summary that
    cannot be written says every run is saved; the same command again, with room, loads them and writes it."""
    compare_args = ["compare", "pendulum-friction", *QUICK, "--variants", "adaptive", "--seeds", "2", "--workers",
                    "1", "--out", "out"]
    run = cli_under_a_file_size_limit(compare_args, 8_000, tmp_path)
    assert run.returncode == 1 and "Traceback" not in run.stderr and run.stderr.count("\n") == 1, run.stderr
    assert re.search(r"cannot write \S+ in \S*seed0: File too large; .*; pendulum-friction ddp-adaptive seed=0 is "
                     r"lost, the 0 runs of this job saved or loaded before it are kept", run.stderr), run.stderr
    run = cli_under_a_file_size_limit(compare_args, 60_000, tmp_path)
    assert run.returncode == 1 and "Traceback" not in run.stderr and run.stderr.count("\n") == 1, run.stderr
    assert re.search(r"cannot write convergence\.png in \S*out: File too large; .*; every run is saved under "
                     r"\S*out: the same command again, with room, loads them and writes the summary", run.stderr)
    run = cli_under_a_file_size_limit(compare_args, 0, tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.count(": loaded success=") == 2
    assert (tmp_path / "out" / "convergence.png").stat().st_size > 60_000
