"""`spikepingpong bench camera-model`: the camera model against the rendered camera, on the same shots.

The same 60 launcher shots (seed 31,000, never the model's fitting seed) run twice through the whole
loop with System 1 and the fixed stroke: once with rendered frames through the detector, once with the
camera model (sim/camera_model.py). Compared: the per-frame 3-D measurement error against the truth and
System 1's committed hit-point error per shot (median, p90, their ratio, and a two-sample
Kolmogorov-Smirnov test), and the hit rates. The model path is meant for data only when the medians and
the p90s agree within 10 %.
"""

from __future__ import annotations

from spikepingpong.runtime.camera_fit import compare


def run(shots: int = 60, seed: int = 31_000) -> dict:
    return compare(shots, seed)


def rows(result: dict) -> list[tuple[str, str, str]]:
    out = []
    for key, label in (("measurement_error_mm", "3-D measurement error per frame (mm)"),
                       ("hit_point_error_mm", "System 1 hit-point error per shot (mm)")):
        r = result[key]
        for q in ("median", "p90"):
            ratio = r["model_over_rendered"][q]
            if ratio is None:
                out.append((f"{label}, {q}", "-", "no samples on one path"))
                continue
            out.append((f"{label}, {q}", f"model {r['model'][q]:.1f} (x{ratio:.2f})",
                        f"rendered {r['rendered'][q]:.1f}; within 10 %: {'yes' if abs(ratio - 1) <= 0.1 else 'no'}"))
        ks = "-" if r["ks_statistic"] is None else f"D = {r['ks_statistic']:.3f}, p = {r['ks_pvalue']:.2g}"
        out.append((f"  KS two-sample test, n = {r['rendered']['n']} / {r['model']['n']}", ks, ""))
    h = result["hit_rate"]
    out.append(("hit rate", f"model {100 * h['model']:.0f} %", f"rendered {100 * h['rendered']:.0f} %"))
    out.append(("the model path may be used for data", "yes" if result["agree"] else "no",
                "medians and p90s within 10 %"))
    return out
