"""Figures of the scenario report: matplotlib, saved as PNG, made to be read by people."""
from __future__ import annotations

from pathlib import Path

from rigidfmu_build.extras import require

require("report", "the scenario report", "matplotlib")
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# the report's look, applied per figure (plt.rc_context) so importing this module changes
# nothing for other matplotlib users in the process
STYLE = {"font.size": 11, "axes.grid": True, "grid.alpha": 0.3, "figure.dpi": 100,
         "legend.fontsize": 9}
COMPONENTS = ("x", "y", "z")
CASE_STYLES = ({"color": "tab:blue", "ls": "-"}, {"color": "tab:red", "ls": "--"})


def styled(fn):
    """Run a figure function under the report's style."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with plt.rc_context(STYLE):
            return fn(*args, **kwargs)
    return wrapper


def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def equal_3d(ax, points, pad=0.05):
    """Equal scaling on the three axes around the given points."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    center = 0.5 * (pts.max(axis=0) + pts.min(axis=0))
    half = 0.5 * float(np.max(pts.max(axis=0) - pts.min(axis=0))) * (1 + pad) or 1.0
    ax.set_xlim(center[0] - half, center[0] + half)
    ax.set_ylim(center[1] - half, center[1] + half)
    ax.set_zlim(center[2] - half, center[2] + half)
    ax.set_box_aspect((1, 1, 1))


@styled
def omega_components(cases, path):
    """Body-frame omega components of every case, one panel per component."""
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for case, style in zip(cases, CASE_STYLES):
        for k, ax in enumerate(axes):
            ax.plot(case["t"], case["omega"][:, k], label=case["name"], **style)
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"ω_{COMPONENTS[k]} [rad/s]")
    axes[0].legend(loc="upper right")
    axes[0].set_title("Body angular velocity: constant for the plain cube, precessing with the corner mass")
    axes[-1].set_xlabel("time [s]")
    return save(fig, path)


@styled
def omega_body_path(cases, axis, path):
    """Path of omega in the body frame: a point for the plain cube, a cone about the diagonal."""
    fig = plt.figure(figsize=(7.5, 7))
    ax = fig.add_subplot(projection="3d")
    pts = [np.zeros((1, 3))]
    for case, style in zip(cases, CASE_STYLES):
        w = case["omega"]
        if np.ptp(w, axis=0).max() < 1e-9:
            ax.scatter(*w[0], color=style["color"], s=60, label=f"{case['name']}: a fixed point")
        else:
            ax.plot(w[:, 0], w[:, 1], w[:, 2], color=style["color"], lw=1.8,
                    label=f"{case['name']}: a cone about the diagonal")
            # a few generators of the cone swept by omega, from the origin
            for k in np.linspace(0, len(w) - 1, 9, dtype=int):
                ax.plot(*np.vstack([np.zeros(3), w[k]]).T, color=style["color"], lw=0.5, alpha=0.5)
        pts.append(w)
    e = np.asarray(axis, float) / np.linalg.norm(axis)
    reach = 1.15 * float(np.max(np.linalg.norm(np.vstack(pts), axis=1)))
    ax.plot(*np.outer([0, reach], e).T, color="k", lw=1.2, ls=":", label="body diagonal (symmetry axis)")
    pts.append(np.outer([0, reach], e))
    ax.set_xlabel("ω_x [rad/s]")
    ax.set_ylabel("ω_y [rad/s]")
    ax.set_zlabel("ω_z [rad/s]")
    equal_3d(ax, np.vstack(pts))
    ax.view_init(elev=12, azim=-75)
    ax.legend(loc="upper left")
    ax.set_title("ω seen from the body")
    return save(fig, path)


@styled
def invariants(cases, path):
    """Relative drift of T_rot and of the inertial spin angular momentum."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for case, style in zip(cases, CASE_STYLES):
        T = case["T_rot"]
        L = case["L_spin"]
        axes[0].plot(case["t"], T / T[0] - 1, label=case["name"], **style)
        axes[1].plot(case["t"], np.linalg.norm(L - L[0], axis=1) / np.linalg.norm(L[0]),
                     label=case["name"], **style)
    axes[0].set_ylabel("T_rot / T_rot(0) − 1")
    axes[1].set_ylabel("|L_spin − L_spin(0)| / |L_spin(0)|")
    axes[1].set_xlabel("time [s]")
    axes[0].legend()
    axes[0].set_title("Torque-free invariants (round-off level: both conserved)")
    for ax in axes:
        ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    return save(fig, path)


@styled
def attitude_difference(t, angle, path):
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.plot(t, np.degrees(angle), color="tab:purple")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title("Attitude difference between the two cases: angle of R_plainᵀ R_mass")
    return save(fig, path)


@styled
def center_offset(case, path):
    """Geometric center of the cube relative to the center of mass, inertial frame."""
    d = case["r_center"] - case["r"]
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(d[:, 0] * 100, d[:, 1] * 100, d[:, 2] * 100, color="tab:red", lw=1)
    ax.scatter([0], [0], [0], color="k", s=30, label="center of mass")
    ax.set_xlabel("x [cm]")
    ax.set_ylabel("y [cm]")
    ax.set_zlabel("z [cm]")
    L_dir = case["L_spin"][0] / np.linalg.norm(case["L_spin"][0])
    equal_3d(ax, np.vstack([d * 100, np.zeros((1, 3)), 1.2 * np.max(np.linalg.norm(d, axis=1)) * 100 * L_dir]))
    radius = float(np.mean(np.linalg.norm(d, axis=1)))
    L = case["L_spin"][0]
    reach = 1.2 * float(np.max(np.linalg.norm(d, axis=1))) * 100
    ax.plot(*np.outer([0, reach], L / np.linalg.norm(L)).T, color="tab:green", lw=1.5,
            label="direction of L (fixed)")
    ax.set_title(f"{case['name']}:\nthe cube's center stays {radius * 100:.3f} cm (= |r_com|) from the "
                 f"center of mass,\ncircling the fixed angular momentum axis")
    ax.legend(loc="upper left")
    return save(fig, path)


@styled
def orbit(t, r, R_earth, path, title):
    """One orbit around the Earth (to scale) in 3D and in the orbit plane."""
    fig = plt.figure(figsize=(13.5, 6))
    fig.subplots_adjust(wspace=0.45)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, np.pi, 20))
    km = 1e-3
    ax.plot_surface(R_earth * km * np.cos(u) * np.sin(v), R_earth * km * np.sin(u) * np.sin(v),
                    R_earth * km * np.cos(v), color="tab:blue", alpha=0.35, linewidth=0)
    ax.plot(*(r * km).T, color="tab:orange", lw=1.5, label="center of mass")
    ax.scatter(*(r[0] * km), color="k", s=25, label="start = end")
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    ax.set_zlabel("z [km]")
    equal_3d(ax, np.vstack([r * km, [[R_earth * km] * 3, [-R_earth * km] * 3]]))
    ax.legend(loc="upper left")
    ax.set_title(title)
    # in-plane view: coordinates in the orbit plane spanned by r0 and the velocity direction
    ax2 = fig.add_subplot(1, 2, 2)
    e1 = r[0] / np.linalg.norm(r[0])
    n = np.cross(r[0], r[len(r) // 4])
    e2 = np.cross(n, e1)
    e2 /= np.linalg.norm(e2)
    ax2.plot(r @ e1 * km, r @ e2 * km, color="tab:orange")
    ax2.add_patch(plt.Circle((0, 0), R_earth * km, color="tab:blue", alpha=0.35))
    ax2.set_aspect("equal")
    ax2.set_xlabel("along r(0) [km]")
    ax2.set_ylabel("along the motion [km]")
    ax2.set_title("in the orbit plane (Earth to scale)")
    return save(fig, path)


@styled
def spinner_angles(runs, path):
    """theta(t) and psi(t) of every spin rate."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for run in runs:
        axes[0].plot(run["t"], np.degrees(run["theta"]), label=run["label"])
        axes[1].plot(run["t"], np.degrees(run["psi"]), label=run["label"])
    axes[0].axhline(90, color="k", lw=0.8, ls=":")
    axes[0].text(0.0, 91, " horizontal", fontsize=9, va="bottom")
    axes[0].set_ylabel("θ: tilt from upward vertical [deg]")
    axes[1].set_ylabel("ψ: precession angle [deg]")
    axes[1].set_xlabel("time [s]")
    axes[0].legend(loc="lower right", ncol=2)
    axes[0].set_title("Heavy top released at θ0 = 30° with zero rates: nutation and precession")
    return save(fig, path)


@styled
def spinner_paths(runs, L, path):
    """Path of the disk center on its sphere of radius L, one 3D panel per spin rate."""
    n = len(runs)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(6 * cols, 5.5 * rows))
    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 36), np.linspace(0, np.pi, 18))
    for k, run in enumerate(runs):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        ax.plot_wireframe(L * np.cos(u) * np.sin(v), L * np.sin(u) * np.sin(v), L * np.cos(v),
                          color="0.8", lw=0.4)
        p = run["p_disk"]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:red", lw=1.2)
        ax.scatter(*p[0], color="k", s=20)
        ax.scatter([0], [0], [0], color="k", marker="^", s=30)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        equal_3d(ax, np.array([[L, L, L], [-L, -L, -L]]))
        ax.set_title(f"disk center, {run['label']}")
    return save(fig, path)
