"""The study's report: ``results.csv`` (one row per shape, method and seed; docs/metrics.md
defines the columns) and ``results.md`` (mean over seeds, with the spread).

Rows are plain dicts; read back from the CSV their values are strings.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from .evaluate import GEODESIC, STUDY_METHODS
from .figures import METHOD_LABELS

# issue 15: a learned skill should follow its held-out demonstration at least 5x closer than
# the geodesic field (no learning) does
FIDELITY_TARGET = 0.2

COLUMNS = ["shape", "method", "seed", "success_rate", "dtwd", "dtwd_train", "velocity_mse",
           "velocity_mse_train", "train_time_s", "eval_time_s", "epochs", "final_loss",
           "off_manifold", "subsample", "radius", "shared_model", "error"]


def failed_row(shape: str, method: str, seed: int, *, epochs: int, subsample: int,
               radius: float, error: str) -> dict:
    """A training failure is a result too: success 0, metrics NaN, the reason kept."""
    nan = float("nan")
    return dict(shape=shape, method=method, seed=seed, success_rate=0.0, dtwd=nan,
                dtwd_train=nan, velocity_mse=nan, velocity_mse_train=nan, train_time_s=nan,
                eval_time_s=nan, epochs=epochs, final_loss=nan, off_manifold=nan,
                subsample=subsample, radius=radius, shared_model=False,
                error=error.replace("\n", " ")[:300])


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def append_rows(path: Path, rows: list[dict]) -> None:
    """Append rows to the CSV, writing the header first if the file is new."""
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r[k]) for k in COLUMNS})


def read_rows(path: Path) -> list[dict]:
    """The CSV's rows ([] if there is no file yet)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _stats(values: list[float]) -> tuple[float, float]:
    n = len(values)
    mean = sum(values) / n
    std = (sum((v - mean) ** 2 for v in values) / (n - 1)) ** 0.5 if n > 1 else 0.0
    return mean, std


def _shape_line(shape: str, method: str, sel: list[dict], geodesic_dtwd: float) -> str:
    sr = [float(r["success_rate"]) for r in sel]
    d, dt_, mse, tt, off = ([float(r[k]) for r in sel] for k in
                            ("dtwd", "dtwd_train", "velocity_mse", "train_time_s", "off_manifold"))
    md, sd = _stats(d)
    mdt, sdt = _stats(dt_)
    mm, sm = _stats(mse)
    mt, _ = _stats(tt)
    shared = any(str(r["shared_model"]) == "True" for r in sel)
    ratio = md / geodesic_dtwd if geodesic_dtwd > 0 else float("nan")  # NaN: no geodesic row
    return (f"| {shape} | {METHOD_LABELS[method]} | {len(sel)} | "
            f"{_stats(sr)[0]:.2f} ({min(sr):.1f}) | {md:.4f} ± {sd:.4f} | "
            f"{'–' if ratio != ratio else f'{ratio:.3f}'} | "
            f"{mdt:.4f} ± {sdt:.4f} | {mm:.4g} ± {sm:.2g} | {max(off):.3g} | "
            f"{mt:.0f}{' (shared)' if shared else ''} |")


def _mean_dtwd(rows: list[dict], shape: str, method: str) -> float:
    sel = [float(r["dtwd"]) for r in rows if r["shape"] == shape and r["method"] == method]
    return _stats(sel)[0] if sel else float("nan")


def _worst_ratio(rows: list[dict], method: str, shapes: list[str]) -> str:
    """The largest over shapes of mean DTWD(method) / mean DTWD(geodesic field), and where."""
    ratios = _ratios(rows, method, shapes)
    if not ratios:
        return "–"
    q, s = max(ratios)
    return f"{q:.3f} ({s})"


def _ratios(rows: list[dict], method: str, shapes: list[str]) -> list[tuple[float, str]]:
    """(mean DTWD(method) / mean DTWD(geodesic field), shape) where both were measured."""
    ratios = [(_mean_dtwd(rows, s, method) / _mean_dtwd(rows, s, GEODESIC), s) for s in shapes]
    return [(q, s) for q, s in ratios if q == q]  # q is NaN where a method is missing


def _within(rows: list[dict], method: str, shapes: list[str],
            target: float = FIDELITY_TARGET) -> str:
    """How many shapes reach the fidelity target: DTWD at most ``target`` x the geodesic's."""
    ratios = _ratios(rows, method, shapes)
    return f"{sum(q <= target for q, _ in ratios)}/{len(ratios)}" if ratios else "–"


def results_table(rows: list[dict], unit: str = "rad") -> str:
    """Markdown: one line per shape and method, mean +- std over seeds (min for success, max
    for the off-manifold distance), then one line per method over every shape.  ``unit``: the
    manifold's distance unit ("" where it has none)."""
    u = f" ({unit})" if unit else ""
    u2 = f" ({unit}²/s²)" if unit else " (1/s²)"
    shapes = list(dict.fromkeys(r["shape"] for r in rows))
    lines = [f"| shape | method | seeds | success rate % (min) | DTWD test{u} | "
             f"DTWD / geodesic field's | DTWD train{u} | velocity MSE test{u2} | "
             "off-manifold (max) | train time (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in shapes:
        geodesic = _mean_dtwd(rows, s, GEODESIC)
        for m in STUDY_METHODS:
            sel = [r for r in rows if r["shape"] == s and r["method"] == m]
            if sel:
                lines.append(_shape_line(s, m, sel, geodesic))
    lines.append("")
    lines.append(f"| method | models | mean success % | models at 100% | mean DTWD test{u} | "
                 "largest DTWD / geodesic field's (shape) | shapes at most 1/5 of it |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- |")
    for m in STUDY_METHODS:
        sel = [r for r in rows if r["method"] == m]
        if not sel:
            continue
        sr = [float(r["success_rate"]) for r in sel]
        full = sum(v >= 100.0 for v in sr)
        lines.append(f"| {METHOD_LABELS[m]} | {len(sel)} | {_stats(sr)[0]:.2f} | "
                     f"{full}/{len(sel)} | {_stats([float(r['dtwd']) for r in sel])[0]:.4f} | "
                     f"{_worst_ratio(rows, m, shapes)} | {_within(rows, m, shapes)} |")
    return "\n".join(lines) + "\n"


def write_markdown(path: Path, rows: list[dict], *, command: str, settings: dict,
                   wall_s: float, title: str = "LASA on S²: RSDS vs EuclideanFlow",
                   unit: str = "rad") -> None:
    """``results.md``: the command, its settings and the settings found in the rows, the table."""
    in_rows = {k: sorted({r[k] for r in rows}) for k in ("epochs", "subsample", "radius")}
    text = [f"# {title}", "",
            f"Command: `{command}`  ", f"Wall time: {wall_s:.0f} s  ",
            f"Settings of the rows: `{json.dumps(in_rows)}`  ",
            f"Settings of this command: `{json.dumps(settings, sort_keys=True)}`", "",
            results_table(rows, unit)]
    path.write_text("\n".join(text))
