"""Run a `shotcrete batch` plan's rows on a Dask distributed cluster.

Each row is one Dask task that runs the shotcrete binary (`shotcrete batch PLAN --out DIR --row K`) on a
worker and returns the row's report. The binary skips a row whose report is already there for the same scene
and tool, so a task that Dask runs again after a worker is lost finishes its row once. When every row is done,
`shotcrete collect DIR` writes `DIR/batch.csv`: the same table `shotcrete batch` writes for the same plan.

The plan, the scene files and the output folder must be reachable under the same paths from every worker
(a shared file system), and every worker must have the binary.
"""

from .cluster import RowResult, list_rows, run_plan

__all__ = ["RowResult", "list_rows", "run_plan"]
