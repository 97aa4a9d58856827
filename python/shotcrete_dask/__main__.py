"""`shotcrete-dask PLAN --out DIR --scheduler tcp://HOST:8786`: a plan's rows on a Dask cluster."""

import argparse
import sys

from .cluster import run_plan


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="shotcrete-dask", description=__doc__)
    p.add_argument("plan", help="the plan: CSV of --set columns, or a RON product (as for shotcrete batch)")
    p.add_argument("--out", required=True, help="the output folder (shared by every worker)")
    p.add_argument("--scheduler", required=True, help="the Dask scheduler's address, tcp://HOST:8786")
    p.add_argument("--binary", default="shotcrete", help="the shotcrete binary on the workers")
    p.add_argument("--threads", type=int, default=1, help="threads per row")
    p.add_argument("--scene", default=None, help="the scene of rows that name none")
    a = p.parse_args(argv)
    try:
        results = run_plan(a.plan, a.out, a.scheduler, a.binary, a.threads, a.scene)
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bad = [r for r in results if r.status not in ("ran", "skipped")]
    for r in results:
        print(f"{r.name}: {r.status} on {r.worker}", file=sys.stderr)
    return 3 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
