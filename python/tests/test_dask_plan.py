"""A 20-row plan on a real Dask cluster (a scheduler and two workers as processes on 127.0.0.1), one worker
killed mid-plan: every row finishes exactly once, and the table and reports equal a local
`shotcrete batch` of the same plan (timings aside)."""

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

BINARY = os.environ.get("SHOTCRETE_BIN")
REPO = Path(__file__).resolve().parents[2]
TIMINGS = {"wall_time_s", "realtime_factor", "process_time_s"}

pytestmark = pytest.mark.skipif(not BINARY, reason="SHOTCRETE_BIN names no shotcrete binary")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(args, log):
    # The workers import the task's module: this package, from the repository (pip install ./python elsewhere).
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "python"), os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)


def write_plan(path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["seed", "simulation.duration_s", "nozzles[0].motion.Raster.speed_m_s", "nozzles[0].nozzle.rate_per_s"])
        for k in range(20):
            w.writerow([k + 1, 0.4, [0.5, 1.0, 1.5, 2.0][k % 4], 40000])


def table(path: Path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]


def report(path: Path):
    r = json.loads(path.read_text())
    return {k: v for k, v in r.items() if k not in TIMINGS}


def test_a_plan_survives_a_lost_worker_and_equals_a_local_batch(tmp_path):
    sys.path.insert(0, str(REPO / "python"))
    from shotcrete_dask import run_plan

    plan = tmp_path / "plan.csv"
    write_plan(plan)
    scene = str(REPO / "scenes" / "wall.ron")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    logs = open(tmp_path / "dask.log", "w")
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    scheduler = start(dask + ["--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"], logs)
    worker_cmd = [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                  "--nworkers", "1", "--dashboard-address", ":0", "--host", "127.0.0.1"]
    workers = [start(worker_cmd, logs) for _ in range(2)]
    try:
        from distributed import Client

        client = Client(address, timeout=60)
        client.wait_for_workers(2, timeout=60)
        victim = sorted(client.scheduler_info()["workers"])[0]
        victim_pid = client.run(os.getpid, workers=[victim])[victim]
        ran_log = tmp_path / "ran.log"
        ran_log.touch()
        out = tmp_path / "dask_out"
        results = {}

        def plan_it():
            try:
                results["rows"] = run_plan(str(plan), str(out), address, BINARY, 1, scene, str(ran_log), client=client)
            except BaseException as e:  # noqa: BLE001 - reported by the main thread
                results["error"] = e

        runner = threading.Thread(target=plan_it)
        runner.start()
        # Kill the victim (its nanny and worker, as a machine lost) once a few rows are done.
        deadline = time.time() + 120
        while len(ran_log.read_text().split()) < 4 and time.time() < deadline and runner.is_alive():
            time.sleep(0.05)
        assert "error" not in results, f"the plan failed: {results.get('error')!r}"
        killed_at = len(ran_log.read_text().split())
        victim_proc = next(w for w in workers if victim_pid in (w.pid, *children(w.pid)))
        os.killpg(victim_proc.pid, signal.SIGKILL)
        runner.join(timeout=300)
        assert not runner.is_alive(), "the plan did not finish"
        assert "error" not in results, f"the plan failed: {results.get('error')!r}"
        rows = results["rows"]
        assert 4 <= killed_at < 20, f"the worker was killed after {killed_at} rows, not mid-plan"
        assert len(client.scheduler_info()["workers"]) == 1, "one worker is left"
        # Every row finished exactly once: each ran one time (a task run again found its row done).
        ran = ran_log.read_text().split()
        names = [f"row-{k:04d}" for k in range(1, 21)]
        assert sorted(ran) == names, f"rows run: {sorted(ran)}"
        assert [r.name for r in rows] == names
        assert all(r.status in ("ran", "skipped") for r in rows)
        assert len({r.worker for r in rows}) == 2, "both workers ran rows"
        client.close()
    finally:
        for p in workers + [scheduler]:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        logs.close()

    local = tmp_path / "local_out"
    done = subprocess.run([BINARY, "batch", str(plan), "--out", str(local), "--jobs", "2", "--scene", scene],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert table(out / "batch.csv") == table(local / "batch.csv")
    for name in names:
        assert report(out / name / "report.json") == report(local / name / "report.json"), name
    # Run again: every row is skipped, nothing recomputed.
    again = subprocess.run([BINARY, "batch", str(plan), "--out", str(local), "--scene", scene],
                           capture_output=True, text=True)
    assert again.returncode == 0 and again.stderr.count(": skipped (") == 20, again.stderr


def children(pid: int):
    """Every descendant process id of `pid` (the nanny's worker)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(entry.name))
                out.extend(children(int(entry.name)))
    return out
