"""Why does a display of 72 projectors score below one of 24? The error breakdown answers.

The bundled embryo scan (``data/embryo``) on two displays that differ only in the projector count,
``Display.design(24)`` and ``Display.design(72)`` (the seed's split layout: a row spanning the
screen width, side mirrors, the pitch ``W / (N D)`` and ``Phi`` from the ripple rule), rendered
at the same projector resolution. For eyes at the virtual observer's distance across the viewing
zone, :func:`lfsim.observer.error_breakdown` splits each predicted view's error against the ideal
view (the volume seen directly) into

* **geometric**: Eq. 1's perspective against the true one (0 at ``h = 1`` for eyes at ``V``'s
  height and distance),
* **spatial**: the projector pixel grid and the display's ``s(z)`` level of detail,
* **angular**: finitely many views (crosstalk through the lobe, ghosts, flat-field ripple),
* **coverage**: screen pixels the eye sees unlit,

as shares of the MSE that sum to it exactly (see :mod:`lfsim.observer.breakdown`). The script
prints one line per (display, eye), the mean per display, and names the part whose share changes
most between the two: that is the reason for the difference in score. A control display, 72
projectors with the 24-projector display's ``Phi`` (so the same ``s(z)``), tells whether that part
follows the view count or the lobe width. Numbers and the settings go to
``OUT/error_breakdown.json``, the share maps of the middle eye to ``OUT/error_breakdown_maps.png``.

Measured (LLVM, 2 shared cores, projectors 160 x 120, 3 eyes at V's distance, about 4 min): with
eye images of 128 x 72 (13 mm per eye pixel on the screen) N = 72 scores 34.20 dB against
35.64 dB for N = 24, 92 % of the difference in the spatial part, which follows Phi (72 views with
the 24-view Phi: 35.78 dB); with 384 x 216 eye images (4.5 mm) N = 72 scores 38.35 dB against
37.12 dB. The narrower lobe of 72 views gives a finer s(z) (2.9 mm at 0.1 m against 5.7 mm), and a
coarse eye image renders the ideal view at a coarser level of detail than the display shows: the
reference, not the display, made N = 72 look worse.

Run: ``.venv/bin/python -m experiments.error_breakdown [--out error_breakdown_out] [--quick]
[--eye-size W H]`` (``--quick``: tiny sizes, the smoke test). Uses only the public API.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
#: (projector image, eye image, eyes) per mode
SIZES = {"quick": ((48, 36), (48, 27), 2), "cpu": ((160, 120), (128, 72), 3)}
COUNTS = (24, 72)


def build_store(volume: Path, out: Path, empty_below: float) -> Path:
    """The bricked store of ``volume`` (built once, reused on later runs)."""
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    path = out / (volume.stem + ".lfs")
    if not path.exists():
        preprocess(open_volume(volume), path, BuildParams(empty_below=empty_below), progress=False)
    return path


def eye_row(display, n: int) -> list[tuple[float, float, float]]:
    """``n`` eyes at ``V``'s height and distance over the middle 80 % of the viewing zone."""
    lo, hi = display.viewing_zone(display.observer_distance)
    xs = np.linspace(0.8 * lo, 0.8 * hi, n) if n > 1 else [display.observer_x]
    return [(float(x), display.observer_height, display.observer_distance) for x in xs]


def breakdown_for(store, count: int, tf, proj_res, eye_res, n_eyes: int,
                  phi_deg: float | None = None) -> dict:
    """Render the light field of ``Display.design(count, phi_deg=...)`` and break down every
    eye's error."""
    from lfsim.display_model import Display, LightFieldRenderer
    from lfsim.observer import EyeCamera, error_breakdown

    display = Display.design(count, phi_deg=phi_deg)
    eyes = eye_row(display, n_eyes)
    fov = max(EyeCamera(e, resolution=eye_res).auto_fov_deg(display.screen_size) for e in eyes)
    cams = [EyeCamera(e, resolution=eye_res, fov_x_deg=fov) for e in eyes]
    t0 = time.perf_counter()
    with LightFieldRenderer(store, display, tf, resolution=proj_res) as lf:
        images = lf.converge().images
        t1 = time.perf_counter()
        parts = error_breakdown(lf.renderer, display, images, cams)
    t2 = time.perf_counter()
    label = f"{count}" if phi_deg is None else f"{count}*"
    middle = parts[len(parts) // 2]                 # for the figure
    maps = {"ideal": middle.images["ideal"], "predicted": middle.images["predicted"],
            **middle.maps}
    return {"display": repr(display), "count": count, "label": label,
            "phi_deg": display.angular_accuracy_deg,
            "pitch_deg": float(np.degrees(display.virtual_pitch)),
            "s_0.1m": float(display.spatial_resolution(0.1)),
            "pixel_m": display.screen_width / proj_res[0],
            "eye_pixel_m": 2 * math.tan(math.radians(fov) / 2) / eye_res[0]
            * display.observer_distance,
            "eyes": [b.summary() for b in parts],
            "mean": _mean(parts), "seconds": {"light_field": t1 - t0, "breakdown": t2 - t1},
            "_maps": maps}


def plot_maps(results: list[dict], path: Path) -> None:
    """One row per display (its middle eye): ideal and predicted views, then each part's share
    map ``e . d_k`` on one colour scale per row (red adds error, blue cancels some)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cols = ["ideal", "predicted", "geometric", "spatial", "angular", "coverage"]
    fig = Figure(figsize=(2.6 * len(cols), 1.7 * len(results) + 0.4), dpi=110,
                 layout="constrained")
    FigureCanvasAgg(fig)
    for r, res in enumerate(results):
        maps = res["_maps"]
        peak = max(float(maps["ideal"].max()), 1e-12)
        lim = max(max(float(np.abs(maps[k]).max()) for k in cols[2:]), 1e-30)
        for c, k in enumerate(cols):
            ax = fig.add_subplot(len(results), len(cols), r * len(cols) + c + 1)
            if c < 2:
                ax.imshow(np.clip(maps[k] / peak, 0, 1), interpolation="nearest")
            else:
                im = ax.imshow(maps[k], cmap="RdBu_r", vmin=-lim, vmax=lim,
                               interpolation="nearest")
            share = "" if c < 2 else f" {100 * res['mean']['parts'][k]['fraction']:.0f} %"
            ax.set_title(f"N={res['label']} {k}{share}", fontsize=8)
            ax.set_axis_off()
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle("error share maps e.d_k of the middle eye (the shares sum to the MSE); % = mean "
                 "share over the eyes", fontsize=9)
    fig.savefig(path)


def _mean(parts) -> dict:
    """Mean over eyes of the total MSE and of each part's share and own MSE."""
    rows = [b.summary() for b in parts]
    names = list(rows[0]["parts"])
    return {"total_mse": float(np.mean([r["total_mse"] for r in rows])),
            "psnr_db": float(np.mean([r["psnr_db"] for r in rows])),
            "parts": {k: {q: float(np.mean([r["parts"][k][q] for r in rows]))
                          for q in ("share", "fraction", "mse")} for k in names}}


def explain(results: list[dict]) -> str:
    """Which part's share of the MSE changes most from the first display to the second."""
    a, b = results[0]["mean"], results[1]["mean"]
    delta = {k: b["parts"][k]["share"] - a["parts"][k]["share"] for k in a["parts"]}
    worst = max(delta, key=lambda k: abs(delta[k]))
    na, nb = results[0]["count"], results[1]["count"]
    verb = "scores below" if b["total_mse"] > a["total_mse"] else "scores above"
    lines = [(f"N = {nb} {verb} N = {na}: mean MSE {b['total_mse']:.3g} vs {a['total_mse']:.3g} "
              f"({b['psnr_db']:.2f} dB vs {a['psnr_db']:.2f} dB).")]
    change = max(abs(b["total_mse"] - a["total_mse"]), 1e-30)
    for k, d in sorted(delta.items(), key=lambda kv: -abs(kv[1])):
        lines.append(f"  {k:9s} share {a['parts'][k]['share']:.3g} -> {b['parts'][k]['share']:.3g}"
                     f" (change {d:+.3g}, {100 * d / change:+.0f} % of the change in MSE)")
    ra, rb, rc = results
    lines.append(f"The {worst} part moves most. Between the displays: view pitch "
                 f"{ra['pitch_deg']:.3g} -> {rb['pitch_deg']:.3g} deg, Phi {ra['phi_deg']:.3g} -> "
                 f"{rb['phi_deg']:.3g} deg, so s(z) = s0 + 2|z| tan(Phi/2) at z = 0.1 m "
                 f"{1e3 * ra['s_0.1m']:.2f} -> {1e3 * rb['s_0.1m']:.2f} mm, against a projector "
                 f"pixel of {1e3 * ra['pixel_m']:.2f} mm and an eye pixel of "
                 f"{1e3 * ra['eye_pixel_m']:.2f} mm on the screen (the ideal view's level of "
                 f"detail) at these resolutions.")
    c = rc["mean"]["parts"]
    lines.append(f"Control, 72 views with Phi = {rc['phi_deg']:.3g} deg: MSE "
                 f"{rc['mean']['total_mse']:.3g} ({rc['mean']['psnr_db']:.2f} dB); {worst} share "
                 f"{c[worst]['share']:.3g} (24: {a['parts'][worst]['share']:.3g}, "
                 f"72: {b['parts'][worst]['share']:.3g}); angular share "
                 f"{c['angular']['share']:.3g}.")
    follows_phi = (abs(c[worst]["share"] - a["parts"][worst]["share"])
                   < abs(c[worst]["share"] - b["parts"][worst]["share"]))
    lines.append(f"  So the {worst} part follows the "
                 + ("lobe width Phi (through s(z)), not the number of views."
                    if follows_phi else "number of views, not the lobe width Phi."))
    ang = (a["parts"]["angular"]["share"], b["parts"]["angular"]["share"])
    if worst == "spatial" and follows_phi and delta["spatial"] > 0 \
            and rb["s_0.1m"] < rb["eye_pixel_m"]:
        lines.append("  The narrower lobe makes s(z) finer than the eye pixel: the display draws "
                     "detail that the ideal view, rendered at the eye pixel's level of detail, "
                     "does not show, and that difference counts as spatial error. The reference "
                     "is too coarse: use a finer eye image (--eye-size, or the eye at acuity, "
                     "Eye.at_acuity) before comparing displays.")
    elif worst == "spatial" and follows_phi and delta["spatial"] < 0:
        lines.append("  The narrower lobe's finer s(z) brings the views closer to the ideal one "
                     "(the eye pixel resolves that detail).")
    lines.append(f"  The angular share goes {ang[0]:.3g} -> {ang[1]:.3g}.")
    return "\n".join(lines)


def main(argv=None) -> int:
    from lfsim import backend
    from lfsim.renderer import TransferFunction

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=str(REPO / "data" / "embryo" / "embryo.slc"))
    ap.add_argument("--out", default=str(REPO / "error_breakdown_out"))
    ap.add_argument("--empty-below", type=float, default=12.0)
    ap.add_argument("--tf", default="moderately_opaque", help="transfer function preset")
    ap.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    ap.add_argument("--eye-size", type=int, nargs=2, metavar=("W", "H"),
                    help="eye image size (default 128 72; --quick 48 27)")
    args = ap.parse_args(argv)
    backend.select(None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    proj_res, eye_res, n_eyes = SIZES["quick" if args.quick else "cpu"]
    eye_res = tuple(args.eye_size) if args.eye_size else eye_res
    store = build_store(Path(args.volume), out, args.empty_below)
    tf = TransferFunction.preset(args.tf)
    results = []
    print(f"{'N':>3} {'eye x (m)':>9} {'PSNR dB':>8} {'MSE':>9}  "
          + "  ".join(f"{k:>10}" for k in ("geometric", "spatial", "angular", "coverage"))
          + "   (share of the MSE)")
    runs = [(n, None) for n in COUNTS]
    for n, phi in runs + [(COUNTS[1], "control")]:
        if phi == "control":                        # 72 views, the 24-view display's lobe
            phi = results[0]["phi_deg"]
        r = breakdown_for(store, n, tf, proj_res, eye_res, n_eyes, phi)
        results.append(r)
        for e in r["eyes"] + [dict(r["mean"], eye=["mean"])]:
            print(f"{r['label']:>3} {str(e['eye'][0])[:9]:>9} {e['psnr_db']:8.2f} "
                  f"{e['total_mse']:9.3g}  "
                  + "  ".join(f"{100 * p['fraction']:9.1f}%" for p in e["parts"].values()))
    print(f"(72* = 72 projectors with Phi = {results[0]['phi_deg']:g} deg, the 24-view lobe)")
    text = explain(results)
    print(text)
    plot_maps(results, out / "error_breakdown_maps.png")
    for r in results:
        del r["_maps"]
    (out / "error_breakdown.json").write_text(json.dumps(
        {"volume": args.volume, "tf": args.tf, "projector_resolution": list(proj_res),
         "eye_resolution": list(eye_res), "results": results, "explanation": text}, indent=1))
    print(f"numbers: {out / 'error_breakdown.json'}, maps: {out / 'error_breakdown_maps.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
