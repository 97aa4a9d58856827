"""Reads a `shotcrete run` output folder back with independent readers and checks it against report.json.

NumPy recomputes every target's figures from the `.npy` heightfield (area-weighted, as docs/outputs.md
defines them); VTK's own XML readers open every `.vts` and `.vtp` file the `.pvd` collection names and
their points and arrays are compared with the `.npy` files, the hit-count PNGs and the path CSVs; the
timeline's last row is compared with the report. Prints "all checks passed" or fails with the first
difference.

Usage: python3 check_outputs.py OUTPUT_DIR
"""

import csv
import json
import math
import pathlib
import sys
import xml.etree.ElementTree as ET

import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOImage import vtkPNGReader
from vtkmodules.vtkIOXML import vtkXMLPolyDataReader, vtkXMLStructuredGridReader

out = pathlib.Path(sys.argv[1])
report = json.loads((out / "report.json").read_text())
checks = 0


def check(ok, message):
    global checks
    if not ok:
        raise SystemExit(f"FAILED: {message}")
    checks += 1


def close(a, b, rel=1e-6, abs_=1e-12):
    return abs(a - b) <= max(rel * max(abs(a), abs(b)), abs_)


surfaces = {s["name"]: s for s in report["surfaces"]}

# Targets, recomputed in NumPy from the float32 heightfield.
for t in report["targets"]:
    s = surfaces[t["surface"]]
    h = np.load(out / s["heightfield"])
    check(h.dtype == np.float32 and h.shape == (s["grid"][1], s["grid"][0]), f"{s['heightfield']} shape")
    nv, nu = h.shape
    du, dv = s["cell_size_m"]
    (u0, u1), (v0, v1) = t["region_uv_m"]
    iu = np.arange(nu)
    iv = np.arange(nv)
    share_u = np.clip((np.minimum(u1, (iu + 1) * du) - np.maximum(u0, iu * du)) / du, 0.0, 1.0)
    share_v = np.clip((np.minimum(v1, (iv + 1) * dv) - np.maximum(v0, iv * dv)) / dv, 0.0, 1.0)
    a = np.outer(share_v, share_u) * du * dv  # [j, i], like the heightfield
    inside = a > 0
    area = a.sum()
    hd = h.astype(np.float64)
    mean = (a * hd).sum() / area
    std = math.sqrt((a * (hd - mean) ** 2).sum() / area)
    design = t["design_thickness_m"]
    minus, plus = t["tolerance_m"]
    lo, hi = design - minus, design + plus
    name = t["name"]
    check(t["cells"] == int(inside.sum()), f"{name}: cells {t['cells']} vs {inside.sum()}")
    check(close(t["area_m2"], area, 1e-12), f"{name}: area {t['area_m2']} vs {area}")
    check(close(t["mean_thickness_m"], mean), f"{name}: mean {t['mean_thickness_m']} vs {mean}")
    check(close(t["std_thickness_m"], std, 1e-5, 1e-9), f"{name}: std {t['std_thickness_m']} vs {std}")
    check(np.float32(t["min_thickness_m"]) == h[inside].min(), f"{name}: min")
    check(np.float32(t["max_thickness_m"]) == h[inside].max(), f"{name}: max")
    # Percentiles by area: cells in increasing thickness (ties in cell order), the first whose cumulative
    # area reaches the share.
    flat_h, flat_a = h[inside], a[inside]
    order = np.argsort(flat_h, kind="stable")
    cumulative = np.cumsum(flat_a[order])
    for p, key in [(0.05, "p5_thickness_m"), (0.50, "p50_thickness_m"), (0.95, "p95_thickness_m")]:
        k = int(np.searchsorted(cumulative, p * area, side="left"))
        k = min(k, len(order) - 1)
        picks = {flat_h[order[max(k - 1, 0)]], flat_h[order[k]], flat_h[order[min(k + 1, len(order) - 1)]]}
        check(np.float32(t[key]) in picks, f"{name}: {key} {t[key]} not among {sorted(picks)}")
        check(np.float32(t[key]) == flat_h[order[k]] or abs(cumulative[k] - p * area) < 1e-9 * area, f"{name}: {key}")
    cell_share = a.max() / area
    under = a[hd < lo].sum() / area
    over = a[hd > hi].sum() / area
    within = a[(hd >= lo) & (hd <= hi)].sum() / area
    for key, mine in [("under_share", under), ("over_share", over), ("coverage", within)]:
        # A cell whose float64 thickness lies within float32 rounding of a band edge may fall either side.
        check(abs(t[key] - mine) <= cell_share + 1e-12, f"{name}: {key} {t[key]} vs {mine}")
    check(close(t["coverage"] + t["under_share"] + t["over_share"], 1.0, 1e-12), f"{name}: shares add up")
    check(close(t["placed_volume_m3"], (a * hd).sum()), f"{name}: placed volume")
    check(close(t["design_volume_m3"], area * design, 1e-12), f"{name}: design volume")
    check(close(t["top_up_volume_m3"], (a * np.maximum(design - hd, 0.0)).sum(), 1e-5, 1e-12), f"{name}: top-up")
    cv = t["coefficient_of_variation"]
    check((cv is None and mean == 0) or close(cv, std / mean, 1e-5), f"{name}: coefficient of variation")
    check((out / t["deviation_map"]).stat().st_size > 0, f"{name}: deviation map")
    png = vtkPNGReader()
    png.SetFileName(str(out / t["deviation_map"]))
    png.Update()
    w, hgt, _ = png.GetOutput().GetDimensions()
    check(w >= nu and hgt >= nv, f"{name}: deviation map of {w}x{hgt} pixels for {nu}x{nv} cells")

# The waste split adds up to the emitted mass.
waste = report["waste"]
six = sum(waste[k] for k in ["on_target_kg", "rebound_kg", "overspray_kg", "fallout_kg", "on_machine_kg", "airborne_kg"])
check(close(six, report["emitted"]["mass_kg"], 1e-9), f"waste adds up to {six}, emitted {report['emitted']['mass_kg']}")
check(close(waste["airborne_kg"], report["airborne_mass_kg"], 1e-12), "airborne mass")

# The ParaView collection and every file it names.
collection = ET.parse(out / report["paraview"]).getroot()
check(collection.get("type") == "Collection", "scene.pvd is a collection")
files = [d.get("file") for d in collection.iter("DataSet")]
expected = {s["vtk"] for s in report["surfaces"]} | {p.name.replace(".csv", ".vtp") for p in out.glob("*_path.csv")}
check(set(files) == expected, f"collection names {sorted(files)}, expected {sorted(expected)}")


def read(reader, path):
    reader.SetFileName(str(path))
    reader.Update()
    return reader.GetOutput()


for s in report["surfaces"]:
    grid = read(vtkXMLStructuredGridReader(), out / s["vtk"])
    nu, nv = s["grid"]
    dims = [0, 0, 0]
    grid.GetDimensions(dims)
    check(dims == [nu + 1, nv + 1, 1], f"{s['vtk']}: dimensions {dims}")
    thickness = vtk_to_numpy(grid.GetCellData().GetArray("thickness_m")).reshape(nv, nu)
    h = np.load(out / s["heightfield"])
    check(np.array_equal(thickness.astype(np.float32), h), f"{s['vtk']}: thickness equals the .npy")
    hits = vtk_to_numpy(grid.GetCellData().GetArray("hits")).reshape(nv, nu)
    png = read(vtkPNGReader(), out / s["hit_counts"])
    counts = vtk_to_numpy(png.GetPointData().GetScalars()).reshape(nv, nu)
    # VTK reads a PNG bottom row first, as the grid's rows (v up): the same orientation.
    check(np.array_equal(np.minimum(hits, 65535), counts), f"{s['vtk']}: hits equal the hit-count PNG")
    points = vtk_to_numpy(grid.GetPoints().GetData()).reshape(nv + 1, nu + 1, 3)
    du, dv = s["cell_size_m"]
    along_v = np.linalg.norm(points[1:, :, :] - points[:-1, :, :], axis=2)
    check(np.allclose(along_v, dv, rtol=1e-9), f"{s['vtk']}: points {dv} m apart along v")
    chords = np.linalg.norm(points[:, 1:, :] - points[:, :-1, :], axis=2)
    if s["shape"] == "rectangle":
        check(np.allclose(chords, du, rtol=1e-9), f"{s['vtk']}: points {du} m apart along u")
        centred = points.reshape(-1, 3) - points.reshape(-1, 3).mean(axis=0)
        check(np.linalg.svd(centred, compute_uv=False)[2] < 1e-9, f"{s['vtk']}: a rectangle is flat")
    else:
        # A cylinder: the points of a row lie on a circle whose arcs between them are du long.
        row = points[nv // 2]
        p, q, r = row[0], row[nu // 2], row[nu]
        ab, bc, ca = np.linalg.norm(q - p), np.linalg.norm(r - q), np.linalg.norm(p - r)
        radius = ab * bc * ca / (2.0 * np.linalg.norm(np.cross(q - p, r - p)))
        arcs = 2.0 * radius * np.arcsin(chords / (2.0 * radius))
        check(np.allclose(arcs, du, rtol=1e-6), f"{s['vtk']}: arcs of {du} m on a circle of {radius} m")
        check(not np.allclose(chords, du, rtol=1e-9), f"{s['vtk']}: a cylinder is curved")

# Nozzle paths: the CSV and the poly line hold the same samples.
for path_csv in sorted(out.glob("*_path.csv")):
    with open(path_csv) as f:
        rows = list(csv.DictReader(f))
    check(list(rows[0].keys()) == ["time_s", "x_m", "y_m", "z_m", "dx", "dy", "dz"], f"{path_csv.name}: columns")
    table = np.array([[float(r[k]) for k in rows[0].keys()] for r in rows])
    line = read(vtkXMLPolyDataReader(), path_csv.with_suffix(".vtp"))
    points = vtk_to_numpy(line.GetPoints().GetData())
    check(np.array_equal(points, table[:, 1:4]), f"{path_csv.name}: points equal the CSV")
    check(np.array_equal(vtk_to_numpy(line.GetPointData().GetArray("time_s")), table[:, 0]), f"{path_csv.name}: times")
    check(np.allclose(np.linalg.norm(table[:, 4:7], axis=1), 1.0, rtol=1e-9), f"{path_csv.name}: unit directions")
    check(line.GetNumberOfLines() == 1 and line.GetNumberOfPoints() == len(rows), f"{path_csv.name}: one poly line")
    check(np.all(np.diff(table[:, 0]) > 0), f"{path_csv.name}: times increase")

# The timeline's last row is the report's state.
if report.get("timeline"):
    with open(out / report["timeline"]) as f:
        rows = list(csv.DictReader(f))
    last = {k: float(v) for k, v in rows[-1].items()}
    check(close(last["time_s"], report["sim_time_s"], 1e-12), "timeline ends at the run's end")
    check(close(last["emitted_kg"], report["emitted"]["mass_kg"], 1e-12), "timeline: emitted")
    for k in ["on_target_kg", "rebound_kg", "overspray_kg", "fallout_kg", "on_machine_kg", "airborne_kg"]:
        check(close(last[k], waste[k], 1e-12, 1e-15), f"timeline: {k}")
    for t in report["targets"]:
        check(close(last[t["name"] + ".coverage"], t["coverage"], 1e-12), f"timeline: {t['name']} coverage")
        check(close(last[t["name"] + ".mean_thickness_m"], t["mean_thickness_m"], 1e-12), "timeline: mean")
    times = [float(r["time_s"]) for r in rows]
    check(all(b > a for a, b in zip(times, times[1:])), "timeline times increase")

print(f"{checks} checks on {out}: all checks passed")
