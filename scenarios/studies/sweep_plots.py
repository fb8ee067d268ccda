"""Plots of sweep tables (sweep.py): the spinner's theta_max over omega0 x theta0 with the
sleeping-top threshold, and the satellite's body-frame precession period against m0."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rigidfmu_build.extras import require


def _pyplot():
    require("report", "plotting a sweep", "matplotlib")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def is_spinner_grid(df) -> bool:
    return df is not None and {"omega0", "theta0", "theta_max"} <= set(df.columns)


def is_satellite_table(df) -> bool:
    return df is not None and "m0" in df.columns and "period(omega[1])" in df.columns


def plot_spinner_theta_max(df, ax) -> None:
    """Heatmap of theta_max (failed runs blank) with contours, and omega_sleep as a vertical line."""
    ok = df[df["status"] == "ok"]
    table = df.pivot_table(index="theta0", columns="omega0", values="theta_max", aggfunc="first",
                           dropna=False)
    table = table.where(df.pivot_table(index="theta0", columns="omega0",
                                       values="status", aggfunc="first") == "ok")
    om, th = table.columns.to_numpy(float), table.index.to_numpy(float)
    z = table.to_numpy(float)
    mesh = ax.pcolormesh(om, th, z, shading="nearest", cmap="viridis")
    ax.figure.colorbar(mesh, ax=ax, label="theta_max [rad]")
    if z.shape[0] > 1 and z.shape[1] > 1 and np.isfinite(z).sum() > 3:
        cs = ax.contour(om, th, np.ma.masked_invalid(z), levels=[np.pi / 2, 2.0, 2.5, 3.0],
                        colors="w", linewidths=0.8)
        ax.clabel(cs, fmt="%.2f", fontsize=7)
    if "initial(omega_sleep)" in ok.columns and len(ok):
        for w in np.unique(np.round(ok["initial(omega_sleep)"].to_numpy(float), 9)):
            ax.axvline(w, color="r", ls="--", lw=1.2)
            ax.text(w, th.max(), f" omega_sleep = {w:.2f} rad/s", color="r", va="bottom",
                    ha="center", fontsize=8)
    ax.set_xlabel("omega0 (spin) [rad/s]")
    ax.set_ylabel("theta0 (release tilt) [rad]")
    ax.set_title("Spinner: largest tilt theta_max", pad=14)


def plot_satellite_period(df, ax) -> None:
    """Body-frame precession period of omega against m0, coloured by the loaded corner."""
    ok = df[(df["status"] == "ok") & np.isfinite(df["period(omega[1])"])]
    corner_cols = [c for c in ("corner[1]", "corner[2]", "corner[3]") if c in ok.columns]
    if corner_cols:
        labels = ok[corner_cols].astype(int).astype(str).agg(",".join, axis=1)
        for lab in sorted(labels.unique()):
            sel = labels == lab
            ax.plot(ok["m0"][sel], ok["period(omega[1])"][sel], "o", ms=4, label=f"corner ({lab})")
        ax.legend(fontsize=7, ncol=2)
    else:
        ax.plot(ok["m0"], ok["period(omega[1])"], "o", ms=4)
    ax.set_xlabel("m0 (corner mass) [kg]")
    ax.set_ylabel("precession period of omega, body frame [s]")
    ax.set_title("Satellite: body-frame precession period")
    ax.grid(alpha=0.3)


def plot_studies(spinner_df, satellite_df, path) -> Path:
    """One PNG with a panel per table given (either may be None)."""
    plt = _pyplot()
    panels = [(f, d) for f, d in ((plot_spinner_theta_max, spinner_df),
                                  (plot_satellite_period, satellite_df)) if d is not None]
    if not panels:
        raise ValueError("no table to plot")
    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 5), squeeze=False)
    for ax, (f, d) in zip(axes[0], panels):
        f(d, ax)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_table(df, path) -> Path | None:
    """The plot that fits a sweep table, or None if it is neither study."""
    if is_spinner_grid(df):
        return plot_studies(df, None, path)
    if is_satellite_table(df):
        return plot_studies(None, df, path)
    return None
