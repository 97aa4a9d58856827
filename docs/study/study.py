"""The example study of docs/study.md: pass spacing x traverse speed of the wall raster in scenes/wall.ron.

Writes plan.csv (one coat per row: the run lasts as long as the raster takes once over the wall, so every
row sprays the region once), runs it with `shotcrete batch` (or reads a batch.csv given), and draws
coverage_vs_waste.png (matplotlib). Usage, from the repository's top folder:

    python3 docs/study/study.py --binary target/release/shotcrete --out out/study
"""

import argparse
import csv
import math
import subprocess
from pathlib import Path

HERE = Path(__file__).resolve().parent
WIDTH, HEIGHT = 2.0, 1.6  # the raster of scenes/wall.ron
SPACINGS = [0.15, 0.2, 0.25, 0.3, 0.4]
SPEEDS = [0.6, 0.8, 1.0, 1.25, 1.6]
FLIGHT_S = 0.3  # the last particles' flight after the nozzle's last pass


def coat_time(spacing, speed):
    passes = math.floor(HEIGHT / spacing + 1e-9) + 1
    return (passes * WIDTH + (passes - 1) * spacing) / speed


def write_plan(path):
    p = "nozzles[0].motion.Raster."
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", p + "pass_spacing_m", p + "speed_m_s", "simulation.duration_s", "seed"])
        for s in SPACINGS:
            for v in SPEEDS:
                w.writerow([f"s{s:.2f}-v{v:.2f}", s, v, round(coat_time(s, v) + FLIGHT_S, 3), 1])


def chart(table, png):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in csv.DictReader(open(table)) if r["status"] == "ok"]
    p = "nozzles[0].motion.Raster."
    fig, ax = plt.subplots(figsize=(8, 5.5), dpi=110)
    for s in SPACINGS:
        line = sorted((r for r in rows if float(r[p + "pass_spacing_m"]) == s), key=lambda r: float(r[p + "speed_m_s"]))
        xs = [100 * float(r["waste_share"]) for r in line]
        ys = [100 * float(r["rastered.coverage"]) for r in line]
        ax.plot(xs, ys, "o-", label=f"pass spacing {s} m")
        for r, x, y in zip(line, xs, ys):
            ax.annotate(f"{float(r[p + 'speed_m_s']):g} m/s", (x, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
    best = pick(rows)
    ax.plot([100 * float(best["waste_share"])], [100 * float(best["rastered.coverage"])], "k*", markersize=16,
            label=f"pick: {best[p + 'pass_spacing_m']} m at {best[p + 'speed_m_s']} m/s")
    ax.set_xlabel("waste (rebound, overspray, fall-out), % of the emitted mass")
    ax.set_ylabel("coverage of the target (10 mm, 8-16 mm accepted), % of its area")
    ax.set_title("scenes/wall.ron, one coat: pass spacing x traverse speed")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(png)


def pick(rows):
    """The highest coverage; among those within one point of it, the least waste."""
    top = max(float(r["rastered.coverage"]) for r in rows)
    near = [r for r in rows if float(r["rastered.coverage"]) >= top - 0.01]
    return min(near, key=lambda r: float(r["waste_share"]))


def main():
    a = argparse.ArgumentParser()
    a.add_argument("--binary", default="target/release/shotcrete")
    a.add_argument("--out", default="out/study")
    a.add_argument("--jobs", default="2")
    args = a.parse_args()
    plan = HERE / "plan.csv"
    write_plan(plan)
    subprocess.run([args.binary, "batch", str(plan), "--out", args.out, "--jobs", args.jobs, "--scene", "scenes/wall.ron"],
                   check=True)
    chart(Path(args.out) / "batch.csv", HERE / "coverage_vs_waste.png")
    best = pick([r for r in csv.DictReader(open(Path(args.out) / "batch.csv")) if r["status"] == "ok"])
    print("pick:", {k: best[k] for k in best if k.startswith("nozzles") or k in ("waste_share", "rastered.coverage")})


if __name__ == "__main__":
    main()
