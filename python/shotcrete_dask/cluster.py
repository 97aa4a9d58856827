"""Plans on a Dask cluster: one task per row, each running the shotcrete binary."""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """Makes the child end when the worker that started it ends (Linux), so that a lost worker leaves no
    run behind that could write the row's folder beside the task Dask starts again."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        pass


@dataclass
class RowResult:
    """What one row's task did."""

    row: int
    name: str
    status: str
    """"ran", "skipped", "invalid" or "failed" (as `shotcrete batch` says)."""
    report: Optional[dict]
    """The row's report.json, when it has one."""
    worker: str
    """The address of the worker that ran the task."""


def list_rows(binary: str, plan: str, scene: Optional[str] = None) -> list[str]:
    """The plan's row names, in order (`shotcrete batch PLAN --list`)."""
    cmd = [binary, "batch", plan, "--list"] + (["--scene", scene] if scene else [])
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise ValueError(done.stderr.strip() or f"{' '.join(cmd)} exited with {done.returncode}")
    return [line for line in done.stdout.splitlines() if line]


def run_row(binary: str, plan: str, out: str, row: int, name: str, threads: int = 1, scene: Optional[str] = None,
            log: Optional[str] = None) -> RowResult:
    """Runs row `row` (1-based, named `name`) of `plan` into `out`; the task Dask runs on a worker."""
    from distributed import get_worker

    try:
        worker = get_worker().address
    except ValueError:
        worker = "local"
    cmd = [binary, "batch", plan, "--out", out, "--row", str(row), "--threads", str(threads)]
    if scene:
        cmd += ["--scene", scene]
    done = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_die_with_parent)
    # The binary says, on standard error, "<name>: ran", "<name>: skipped (...)", "<name>: invalid: ...",
    # "<name>: failed twice: ..."; anything else (it could not read the plan, say) is a failure of the row.
    status = "failed"
    for line in done.stderr.splitlines():
        if line.startswith(f"{name}: "):
            word = line[len(name) + 2:].split(" ")[0].rstrip(":")
            if word in ("ran", "skipped", "invalid", "failed"):
                status = word
    if status in ("ran", "skipped") and done.returncode != 0:
        status = "failed"
    report_path = Path(out) / name / "report.json"
    report = json.loads(report_path.read_text()) if report_path.exists() and status in ("ran", "skipped") else None
    if log and status == "ran":
        with open(log, "a") as f:
            f.write(f"{name}\n")
    return RowResult(row=row, name=name, status=status, report=report, worker=worker)


def run_plan(plan: str, out: str, scheduler: str, binary: str = "shotcrete", threads: int = 1,
             scene: Optional[str] = None, log: Optional[str] = None, client=None) -> list[RowResult]:
    """Runs every row of `plan` on the Dask cluster at `scheduler` (an address, `tcp://host:8786`, or pass a
    `client`), then writes `out/batch.csv` with `shotcrete collect`. Returns each row's result, in plan
    order. Rows are submitted as pure tasks keyed by plan, output and row, so Dask runs each at most once at
    a time and runs it again only if its worker is lost."""
    from distributed import Client, as_completed

    plan, out = os.path.abspath(plan), os.path.abspath(out)
    names = list_rows(binary, plan, scene)
    os.makedirs(out, exist_ok=True)
    own = client is None
    client = client or Client(scheduler)
    try:
        futures = [
            client.submit(run_row, binary, plan, out, k + 1, names[k], threads, scene, log,
                          key=f"shotcrete-row-{k + 1}-{abs(hash((plan, out))) % 10**12}", retries=1)
            for k in range(len(names))
        ]
        results: dict[int, RowResult] = {}
        for future in as_completed(futures):
            r = future.result()
            results[r.row] = r
    finally:
        if own:
            client.close()
    collect = subprocess.run([binary, "collect", out], capture_output=True, text=True)
    if collect.returncode != 0:
        raise RuntimeError(collect.stderr.strip())
    return [results[k + 1] for k in range(len(names))]
