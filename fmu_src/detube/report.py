"""Writing results: CSV time series, PNG plots and summary.json, into one folder per run.

``write`` takes the results of a run and its summary; a run stopped by a limit of the model returns the results
up to then, which are written like any others (``detube run`` writes a summary with the error alone when a run
cannot start).
"""
import csv
import json
import math
import os

import numpy as np


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def write_csv(path, columns):
    """Write ``{name: sequence}`` as CSV with a header row, 12 significant digits; shorter columns end in empty
    cells (``read_csv`` skips them). The one CSV writer of the project (time series, sweeps, figures)."""
    keys = list(columns)
    n = max((len(columns[k]) for k in keys), default=0)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(keys)
        for i in range(n):
            w.writerow([f"{columns[k][i]:.12g}" if i < len(columns[k]) else "" for k in keys])


def read_csv(path):
    with open(path) as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], rows[1:]
    return {k: np.array([float(r[i]) for r in data if r[i] != ""]) for i, k in enumerate(head)}


def write(outdir, results, summary):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    if results is not None and results.columns.get("time"):
        write_csv(os.path.join(outdir, "timeseries.csv"), results.columns)
        c = results.columns
        t = np.asarray(c["time"])
        fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
        for a, (k, lab) in zip(ax, (("stroke", "stroke [mm]"), ("voltage", "voltage [kV]"),
                                    ("charge", "charge [uC]"), ("force", "force [N]"))):
            scale = {"stroke": 1e3, "voltage": 1e-3, "charge": 1e6, "force": 1.0}[k]
            a.plot(t, np.asarray(c[k]) * scale)
            a.set_ylabel(lab)
            a.grid(alpha=0.3)
        ax[-1].set_xlabel("time [s]")
        fig.suptitle(summary.get("scenario", ""))
        fig.tight_layout()
        fig.savefig(os.path.join(outdir, "timeseries.png"), dpi=90)
        plt.close(fig)
        if "energy_per_cycle_J" in summary and summary.get("cycles_completed"):
            q, v = np.asarray(c["charge"]), np.asarray(c["voltage"])
            fig, a = plt.subplots(figsize=(5.5, 4.5))
            a.plot(q * 1e6, v * 1e-3)
            a.set_xlabel("charge [uC]")
            a.set_ylabel("voltage [kV]")
            e = summary["energy_per_cycle_J"]
            a.set_title(f"voltage-charge loop: {e * 1e3:.3f} mJ per cycle")
            a.grid(alpha=0.3)
            fig.tight_layout()
            fig.savefig(os.path.join(outdir, "loop.png"), dpi=90)
            plt.close(fig)
    if summary.get("wrinkling") and results is not None:
        c = results.columns
        fig, a = plt.subplots(figsize=(5.5, 4.5))
        a.plot(np.asarray(c["voltage"]) * 1e-3, np.asarray(c["stroke"]) * 1e3, ".-", ms=2, lw=0.6)
        for e in summary["wrinkling"]:
            a.annotate(e["to"], (e["voltage_V"] * 1e-3, e["stroke_m"] * 1e3), fontsize=8)
        a.set_xlabel("voltage [kV]")
        a.set_ylabel("stroke [mm]")
        a.set_title("stroke against voltage (wrinkled past loss of tension)", fontsize=9)
        a.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(os.path.join(outdir, "loop.png"), dpi=90)
        plt.close(fig)
    if summary.get("sweep"):
        rows = summary["sweep"]
        write_csv(os.path.join(outdir, "response.csv"), {k: [r[k] for r in rows] for k in rows[0]})
        fig, a = plt.subplots(figsize=(6, 4))
        a.loglog([r["frequency_Hz"] for r in rows], [r["stroke_amplitude_m"] * 1e3 for r in rows], "o-")
        a.set_xlabel("drive frequency [Hz]")
        a.set_ylabel("stroke amplitude [mm]")
        a.grid(alpha=0.3, which="both")
        fig.tight_layout()
        fig.savefig(os.path.join(outdir, "response.png"), dpi=90)
        plt.close(fig)
    with open(os.path.join(outdir, "summary.json"), "w") as fh:
        json.dump(_clean(summary), fh, indent=2)
