"""``ssins montecarlo`` on Dask: Ctrl-C to the process group is one line and exit 130 (the workers print
nothing), and a cluster whose workers are all gone says so within --worker-timeout and exits 1."""

import io
import os
import signal
import subprocess
import sys
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import pytest
import terminal

from space_stable_ins import cli
from space_stable_ins.core import scenario
from space_stable_ins.studies import montecarlo

SSINS = str(Path(sys.executable).parent / "ssins")


@pytest.fixture
def scheduler():
    """A Dask scheduler with no workers (threads of this process); its address."""
    from dask.distributed import LocalCluster
    cluster = LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address=None,
                           scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=50)
    yield cluster.scheduler_address
    cluster.close()


def test_ctrl_c_to_the_process_group_with_a_local_cluster_is_one_line_and_130(tmp_path):
    p = subprocess.Popen([SSINS, "montecarlo", "--scenario", "default", "--runs", "8", "--hours", "2",
                          "--executor", "dask", "--workers", "1", "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                         # a worker whose scheduler went first may log a heartbeat traceback (Dask's, not ours)
                         env=dict(os.environ, PYTHONUNBUFFERED="1", DASK_LOGGING__DISTRIBUTED="critical"),
                         preexec_fn=terminal.foreground)
    first = p.stdout.readline()            # 'montecarlo: Dask LocalCluster of 1 worker at tcp://...'
    time.sleep(1.0)                        # the worker at its first block
    os.killpg(p.pid, signal.SIGINT)        # as a terminal does: the launcher and its worker processes
    out = first + p.communicate(timeout=120)[0]
    assert first.startswith("montecarlo: Dask LocalCluster of 1 worker"), out
    assert p.returncode == 130, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out and "Error" not in out, out
    assert out.strip().splitlines()[-1] == "ssins montecarlo: interrupted", out


def test_a_scheduler_without_workers_fails_within_the_timeout(scheduler, tmp_path):
    err = io.StringIO()
    t0 = time.monotonic()
    with redirect_stderr(err), redirect_stdout(io.StringIO()):
        rc = cli.main(["montecarlo", "--scenario", "default", "--runs", "4", "--scheduler", scheduler,
                       "--worker-timeout", "1", "--out", str(tmp_path)])
    elapsed = time.monotonic() - t0
    lines = [x for x in err.getvalue().replace("\r", "\n").splitlines() if x.strip()]
    assert rc == 1 and elapsed < 30, (elapsed, lines)
    assert "has no worker; waiting up to 1 s" in lines[0], lines
    assert lines[-1].startswith("ssins montecarlo: FAILED: Dask on scheduler") and "no worker for 1 s" in lines[-1]
    assert "0 of 4 blocks of runs were done" in lines[-1], lines
    assert not list(tmp_path.iterdir()), "nothing written by a run that failed"


def test_all_workers_lost_during_a_run(scheduler, ros_env):
    """A worker process killed (SIGKILL) after the first block: the rest waits for a worker, gives up."""
    from dask.distributed import Client
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", scheduler, "--no-nanny",
                               "--nthreads", "1", "--no-dashboard"], env=ros_env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with Client(scheduler) as client:
            client.wait_for_workers(1, timeout=120)
        killed = []

        def progress(fraction):
            if not killed:
                worker.kill()
                killed.append(fraction)
        scn = scenario.load("default").with_changes(duration_h=0.2)
        err = io.StringIO()
        with redirect_stderr(err), pytest.raises(montecarlo.ClusterError, match="no worker for 1 s") as exc:
            montecarlo.run_montecarlo(scn, 8, scheduler=scheduler, progress=progress, worker_timeout=1.0)
        assert killed and 0 < killed[0] < 1
        assert "of 4 blocks of runs were done" in str(exc.value) and "has no worker" in err.getvalue()
    finally:
        worker.kill()
        worker.wait()
