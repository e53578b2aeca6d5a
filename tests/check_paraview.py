"""ParaView itself opens every exported kind and renders it (CI: tests/run_all.sh).

    python tests/check_paraview.py [--study DIR] [--out PNGDIR]

Without ``--study`` it relaxes two tiny runs (a baseline state and a `trajectory` scene's
path, 200 points per surface) and exports them with the functions the export rules call
(umbrella.study.export); with ``--study DIR`` it takes the first exported state and series under
DIR/results/runs instead.  Then Debian's ``pvpython`` (under ``xvfb-run`` when there is no
display: Debian's ParaView renders through X only; ``--force-offscreen-rendering`` crashes)
opens the initial and final VTU and the PVD series and renders each to a PNG, coloured by
an exported array.  The check fails when ParaView cannot read a file, sees other points,
cells, arrays or time steps than the files hold, or renders a blank image (fewer than 2 %
of the pixels off the background, or fewer than 16 colours), or when the series' first and
last frames render alike.  ~10 s (docs/outputs.md).
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# run by pvpython (ParaView's own Python): stdlib and paraview.simple only
RENDER = r'''
import json, sys
from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene, Hide, OpenDataFile,
                             ResetSession, SaveScreenshot, Show, UpdatePipeline)

jobs = json.loads(sys.argv[1])
out = {}
view = GetActiveViewOrCreate("RenderView")
view.ViewSize = [480, 360]
view.OrientationAxesVisibility = 0
for job in jobs:
    src = OpenDataFile(job["file"])
    times = list(getattr(src, "TimestepValues", None) or [])
    shots = []
    for k, t in enumerate(job["times"]):
        UpdatePipeline(time=t, proxy=src)
        view.ViewTime = t
        disp = Show(src, view)
        ColorBy(disp, (job["association"], job["array"], "Magnitude"))
        disp.RescaleTransferFunctionToDataRange(False, True)
        view.ResetCamera()
        png = f'{job["png"]}_{k}.png'
        SaveScreenshot(png, view, ImageResolution=[480, 360])
        shots.append(png)
        Hide(src, view)
    info = src.GetDataInformation()
    out[job["name"]] = dict(points=info.GetNumberOfPoints(), cells=info.GetNumberOfCells(),
                            point_arrays=sorted(src.PointData.keys()), cell_arrays=sorted(src.CellData.keys()),
                            times=times, pngs=shots)
print("RESULT " + json.dumps(out))
'''


def tiny_exports(d):
    """A baseline state and a trajectory path of two tiny runs, exported as the rules do."""
    import pandas as pd

    from umbrella.study import export as X
    from umbrella.model.effects import FrameRecorder
    from umbrella.model.geometry import profiles
    from umbrella.model.mesh import apply_cut, build_base_mesh
    from umbrella.study.meshio import atomic_write_parquet, save_mesh
    from umbrella.study.run import RunSpec

    mesh = apply_cut(build_base_mesh(profiles(None), 200, 7, 0), "linear", 60.0)
    save_mesh(mesh, d / "mesh0")
    ids, x0 = mesh["points"]["id"].to_numpy(), mesh["points"][["x", "y", "z"]].to_numpy(float)
    key = dict(cut="linear", angle=60.0, mesh=0, lambda0=0.8, lambdaR=0.95, p=1.0)
    scene = {"effects": ["trajectory"], "trajectory": {"frames": 6}}
    rec = FrameRecorder()
    _, res = RunSpec({**key, "scene": "moving"}, scene, dict(solver="newton"), {"tip_z": [0.02, 0.3]}).run(mesh, callback=rec)
    atomic_write_parquet(pd.DataFrame({"id": ids, "x": res.x[:, 0], "y": res.x[:, 1], "z": res.x[:, 2]}),
                         d / "positions.parquet")
    atomic_write_parquet(rec.table(ids, x0, res, frames=6), d / "frames.parquet")
    X.export_states(d / "mesh0", d / "positions.parquet", scene, key, d / "run.initial.vtu", d / "run.final.vtu")
    X.export_series(d / "mesh0", d / "frames.parquet", scene, key, d / "run.trajectory.pvd", d / "run.trajectory")
    return d / "run.initial.vtu", d / "run.final.vtu", d / "run.trajectory.pvd"


def study_exports(study):
    runs = Path(study) / "results" / "runs"
    found = [sorted(runs.rglob(f"*.{kind}")) for kind in ("initial.vtu", "final.vtu", "trajectory.pvd")]
    missing = [k for k, f in zip(("initial.vtu", "final.vtu", "trajectory.pvd"), found) if not f]
    if missing:
        sys.exit(f"{runs}: no exported {missing} (run the study with export: {{vtu: true}} and a trajectory scene)")
    return tuple(f[0] for f in found)


def pvpython_command():
    pv = shutil.which("pvpython")
    if pv is None:
        sys.exit("pvpython not found: apt-get install paraview xvfb (tests/run_all.sh does)")
    if os.environ.get("DISPLAY"):
        return [pv]
    xvfb = shutil.which("xvfb-run")
    if xvfb is None:
        sys.exit("no display and no xvfb-run: apt-get install xvfb")
    return [xvfb, "-a", pv]


def blank(png):
    """Why the image is blank, or None: the background is its corner pixel's colour."""
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB")).reshape(-1, 3)
    bg = img[0]
    drawn = np.any(np.abs(img.astype(int) - bg) > 8, axis=1).mean()
    colours = len(np.unique(img, axis=0))
    if drawn < 0.02 or colours < 16:
        return f"{png}: {100 * drawn:.2f} % of the pixels drawn, {colours} colours"
    return None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--study", help="a study directory whose results/runs hold exported files")
    ap.add_argument("--out", help="keep the PNGs in this directory (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    import meshio
    from PIL import Image

    from umbrella.study import export as X

    t0 = time.perf_counter()
    work = Path(tempfile.mkdtemp(prefix="check-paraview-"))
    out = Path(args.out) if args.out else work / "png"
    out.mkdir(parents=True, exist_ok=True)
    try:
        initial, final, pvd = study_exports(args.study) if args.study else tiny_exports(work)
        t_export = time.perf_counter() - t0
        entries = X.read_pvd(pvd)
        want_times = [t for t, _ in entries]
        jobs = [dict(name="initial", file=str(initial), times=[0.0], association="POINTS", array="residual_force"),
                dict(name="final", file=str(final), times=[0.0], association="CELLS", array="strain"),
                dict(name="trajectory", file=str(pvd), times=[want_times[0], want_times[-1]],
                     association="POINTS", array="displacement")]
        for j in jobs:
            j["png"] = str(out / j["name"])
        script = work / "render.py"
        script.write_text(RENDER)
        t1 = time.perf_counter()
        p = subprocess.run(pvpython_command() + [str(script), json.dumps(jobs)], capture_output=True, text=True,
                           timeout=300)
        t_render = time.perf_counter() - t1
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
        if p.returncode != 0 or not line:
            sys.exit(f"pvpython failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
        seen = json.loads(line[0][len("RESULT "):])
        errors = []
        points = {n for n, (w, _, _) in X.EXPORT_ARRAYS.items() if w == "point"}
        cells = set(X.EXPORT_ARRAYS) - points
        for j, path in zip(jobs, (initial, final, entries[-1][1])):
            s, m = seen[j["name"]], meshio.read(path)
            n_cells = sum(len(c.data) for c in m.cells)
            if (s["points"], s["cells"]) != (len(m.points), n_cells):
                errors.append(f"{j['name']}: ParaView sees {s['points']} points, {s['cells']} cells; "
                              f"the file has {len(m.points)}, {n_cells}")
            if set(s["point_arrays"]) != points or set(s["cell_arrays"]) != cells:
                errors.append(f"{j['name']}: ParaView sees arrays {s['point_arrays']} / {s['cell_arrays']}")
            errors += [b for b in map(blank, s["pngs"]) if b]
        if seen["trajectory"]["times"] != want_times:
            errors.append(f"trajectory: ParaView's time steps {seen['trajectory']['times']} != the PVD's {want_times}")
        a, b = (np.asarray(Image.open(f).convert("RGB"), int) for f in seen["trajectory"]["pngs"])
        if np.abs(a - b).max() <= 8:
            errors.append("trajectory: the first and last frames render alike")
        if errors:
            sys.exit("ParaView check failed:\n  " + "\n  ".join(errors))
        pngs = [f for s in seen.values() for f in s["pngs"]]
        print(f"paraview ok: {len(pngs)} renders ({', '.join(Path(f).name for f in pngs)}); "
              f"{len(entries)} time steps; export {t_export:.1f} s, pvpython {t_render:.1f} s")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
