"""3D pictures and animations of the two rigid bodies, drawn from FMU output.

Plain functions on numpy arrays: nothing here runs an FMU, the caller passes the
results (``R`` as an (N, 3, 3) stack of body -> inertial rotations, vectors as
(N, 3) arrays). Only matplotlib (mplot3d) is used.

Drawing primitives (the Python counterparts of the course's MATLAB helpers
MakeFrame / MakeArrow / DrawRectangle / FormatPicture):

    make_frame(ax, origin, R, scale, label, color)   three axes of a frame as labelled arrows
    make_arrow(ax, start, vec, label, color)         one labelled arrow
    draw_box(ax, center, R, edge, color, alpha)      a cube as six shaded faces
    draw_disk(ax, center, R, radius, ...)            a disk in the body x-y plane (axis = body z)
    format_picture(ax, center, half_width, ...)      equal scaling, limits, labels with units

Scenes:

    satellite_animation(cases, path, ...)   the cube satellite's attitude, cases side by side
                                            (satellite_case(res, name, m0) builds a case)
    spinner_animation(t, R, p_disk, path, radius, L, ...)   the heavy top with its nutation trace
    satellite_frame_png(cases, k, path) / spinner_frame_png(t, R, p_disk, k, path, radius, L)

Animations are written as GIF (PillowWriter) and, when ``ffmpeg`` is on the PATH,
also as MP4 next to the GIF.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Callable, Sequence

from rigidfmu_build.extras import require

require("report", "the animation", "matplotlib")
import matplotlib  # noqa: E402

if not os.environ.get("DISPLAY"):
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402,F401
import numpy as np  # noqa: E402
from matplotlib import animation  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

__all__ = [
    "make_frame", "make_arrow", "draw_box", "draw_disk", "format_picture",
    "satellite_case", "satellite_figure", "spinner_figure", "render_frame", "save_animation",
    "satellite_animation", "spinner_animation", "satellite_frame_png", "spinner_frame_png",
    "frame_indices", "COLORS",
]

# one palette for every picture, so a reader learns it once
COLORS = {
    "x": "#d62728", "y": "#2ca02c", "z": "#1f77b4",      # frame axes
    "cube": "#8fb3de", "cube_edge": "#2f4f6f",           # satellite body
    "omega": "#9467bd", "L": "#ff7f0e", "m0": "#111111",
    "disk": "#f2b705", "disk2": "#a0522d", "disk_edge": "#5a3a00",
    "rod": "#222222", "trace": "#9467bd", "shadow": "#9a9a9a", "sphere": "#b0b0b0",
}
FONT = {"title": 12, "label": 10, "tick": 8, "text": 10, "legend": 9}
_LIGHT = np.array([-0.4, -0.6, 1.0]) / np.linalg.norm([-0.4, -0.6, 1.0])


# ----------------------------------------------------------------------------- primitives

def make_arrow(ax, start, vec, label: str = "", color="k", linewidth: float = 2.5,
               head: float = 0.12, label_offset: float = 1.08, fontsize: float | None = None,
               label_shift=(0.0, 0.0, 0.0), **kw):
    """Draw the arrow start -> start + vec (inertial coordinates) with its label at the tip.

    ``head`` is the head length as a fraction of the arrow length; the label sits at
    start + label_offset vec + label_shift. Returns (quiver artist or None, text or None);
    a zero vector draws only the label.
    """
    start = np.asarray(start, float).reshape(3)
    vec = np.asarray(vec, float).reshape(3)
    art = None
    if np.linalg.norm(vec) > 0:
        art = ax.quiver(*start, *vec, color=color, linewidth=linewidth,
                        arrow_length_ratio=head, **kw)
    txt = None
    if label:
        tip = start + label_offset * vec + np.asarray(label_shift, float)
        txt = ax.text(*tip, label, color=color, fontsize=fontsize or FONT["text"],
                      ha="center", va="center", fontweight="bold")
    return art, txt


def make_frame(ax, origin, R, scale: float = 1.0, label: str = "", color=None,
               linewidth: float = 2.0, fontsize: float | None = None):
    """Draw the three axes of the frame with rotation ``R`` (frame -> inertial) at ``origin``.

    The axes are arrows of length ``scale`` labelled x_label, y_label, z_label (plain x, y,
    z when ``label`` is empty). ``color`` is one colour for all three axes or a sequence of
    three; the default is red, green, blue.
    """
    R = np.asarray(R, float).reshape(3, 3)
    if color is None:
        colors = [COLORS["x"], COLORS["y"], COLORS["z"]]
    elif isinstance(color, str) or np.ndim(color) == 1 and len(color) in (3, 4) \
            and not isinstance(color[0], str):
        colors = [color] * 3
    else:
        colors = list(color)
    arts = []
    for i, name in enumerate("xyz"):
        text = f"${name}_{{{label}}}$" if label else f"${name}$"
        arts.append(make_arrow(ax, origin, scale * R[:, i], text, colors[i],
                               linewidth=linewidth, fontsize=fontsize, label_offset=1.2))
    return arts


def _light(ax) -> np.ndarray:
    """A light above and behind the camera of ``ax``, so the faces turned to the reader
    and upwards are bright and the others darker, whatever the view."""
    elev, azim = getattr(ax, "elev", None), getattr(ax, "azim", None)
    if elev is None or azim is None:
        return _LIGHT
    view = _view_dir(elev, azim)
    left = np.cross(np.array([0.0, 0.0, 1.0]), view)
    if np.linalg.norm(left) < 1e-9:
        left = np.array([0.0, 1.0, 0.0])
    d = view + 1.2 * np.array([0.0, 0.0, 1.0]) + 1.0 * left / np.linalg.norm(left)
    return d / np.linalg.norm(d)


def _shade(rgba, normal, ambient: float = 0.3, light=None):
    """Lambert shading of a face colour for a face with unit normal ``normal``."""
    light = _LIGHT if light is None else light
    f = ambient + (1.0 - ambient) * max(0.0, float(np.dot(normal, light)))
    r, g, b, a = rgba
    return (r * f, g * f, b * f, a)


def draw_box(ax, center, R, edge: float, color=None, alpha: float = 0.55,
             edgecolor=None, linewidth: float = 1.0):
    """Draw a cube of edge ``edge`` centred at ``center`` with orientation ``R`` (body -> inertial).

    Six faces in one Poly3DCollection, each shaded by how much it faces a light above
    the camera, the faces turned away from the camera fainter: the cube reads as a solid
    while the translucency keeps what is inside visible.
    """
    center = np.asarray(center, float).reshape(3)
    R = np.asarray(R, float).reshape(3, 3)
    h = edge / 2.0
    base = to_rgba(color or COLORS["cube"], alpha)
    light = _light(ax)
    view = _view_dir(ax.elev, ax.azim) if getattr(ax, "elev", None) is not None else None
    faces, colors = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n_body = np.zeros(3)
            n_body[axis] = sign
            u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]
            corners_b = [h * (n_body + su * u + sv * v)
                         for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            faces.append([center + R @ c for c in corners_b])
            n = R @ n_body
            col = _shade(base, n, light=light)
            if view is not None and np.dot(n, view) < 0:     # a back face: only a hint
                col = (*col[:3], col[3] * 0.3)
            colors.append(col)
    coll = Poly3DCollection(faces, facecolors=colors,
                            edgecolors=to_rgba(edgecolor or COLORS["cube_edge"], 0.9),
                            linewidths=linewidth)
    ax.add_collection3d(coll)
    return coll


def draw_disk(ax, center, R, radius: float, color=None, color2=None, alpha: float = 0.8,
              edgecolor=None, n: int = 72, linewidth: float = 1.2):
    """Draw a disk of ``radius`` in the body x-y plane at ``center`` (symmetry axis = body z).

    With ``color2`` the half with body y < 0 gets that colour, so the spin about the
    symmetry axis shows; the faces are shaded by how much they face a fixed light.
    """
    center = np.asarray(center, float).reshape(3)
    R = np.asarray(R, float).reshape(3, 3)
    normal = R[:, 2]
    light = _light(ax)
    shade_n = normal if np.dot(normal, light) >= 0 else -normal    # both sides lit alike
    c1 = _shade(to_rgba(color or COLORS["disk"], alpha), shade_n, ambient=0.7, light=light)
    halves = []
    if color2 is None:
        ang = [np.linspace(0.0, 2 * np.pi, n, endpoint=False)]
        cols = [c1]
    else:
        m = n // 2
        ang = [np.linspace(0.0, np.pi, m + 1), np.linspace(np.pi, 2 * np.pi, m + 1)]
        cols = [c1, _shade(to_rgba(color2, alpha), shade_n, ambient=0.7, light=light)]
    for a in ang:
        pts_b = np.column_stack([radius * np.cos(a), radius * np.sin(a), np.zeros_like(a)])
        if color2 is not None:
            pts_b = np.vstack([np.zeros(3), pts_b])         # a half disk: a fan from the centre
        halves.append(center + pts_b @ R.T)
    coll = Poly3DCollection(halves, facecolors=cols,
                            edgecolors=to_rgba(edgecolor or COLORS["disk_edge"], 1.0),
                            linewidths=linewidth)
    ax.add_collection3d(coll)
    return coll


def format_picture(ax, center=(0.0, 0.0, 0.0), half_width: float = 1.0, elev: float = 22.0,
                   azim: float = -55.0, title: str = "", unit: str = "m",
                   labels: Sequence[str] = ("x", "y", "z"), zoom: float = 1.0):
    """Equal scaling in 3D: a cube of half width ``half_width`` around ``center``, box aspect
    1:1:1, axis labels with units, the view direction and the title."""
    c = np.asarray(center, float).reshape(3)
    ax.set_xlim(c[0] - half_width, c[0] + half_width)
    ax.set_ylim(c[1] - half_width, c[1] + half_width)
    ax.set_zlim(c[2] - half_width, c[2] + half_width)
    ax.set_box_aspect((1, 1, 1), zoom=zoom)
    ax.view_init(elev=elev, azim=azim)
    for setter, name in zip((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel), labels):
        setter(f"{name} ({unit})", fontsize=FONT["label"], labelpad=2)
    ax.zaxis.set_rotate_label(False)                 # "z (m)" upright, whatever the view
    ax.zaxis.label.set_rotation(0)
    ax.tick_params(labelsize=FONT["tick"], pad=0)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(matplotlib.ticker.MaxNLocator(5))
    if title:
        ax.set_title(title, fontsize=FONT["title"], pad=0)
    return ax


# ----------------------------------------------------------------------------- helpers

def frame_indices(n_samples: int, n_frames: int) -> np.ndarray:
    """Sample indices of ``n_frames`` frames spread evenly over ``n_samples`` samples
    (first and last included; fewer when there are fewer samples)."""
    if n_samples < 1:
        raise ValueError("no samples to animate")
    n = max(1, min(int(n_frames), n_samples))
    return np.unique(np.round(np.linspace(0, n_samples - 1, n)).astype(int))


def _check(t, R, *vecs, names=()):
    t = np.asarray(t, float).reshape(-1)
    R = np.asarray(R, float)
    if R.shape != (t.size, 3, 3):
        raise ValueError(f"R has shape {R.shape}, expected ({t.size}, 3, 3) for {t.size} times")
    out = [t, R]
    for v, name in zip(vecs, names):
        v = np.asarray(v, float)
        if v.shape != (t.size, 3):
            raise ValueError(f"{name} has shape {v.shape}, expected ({t.size}, 3)")
        out.append(v)
    return out


def _nearest(t: np.ndarray, x: float) -> int:
    """Index of the sample of the increasing grid ``t`` nearest to the time ``x``."""
    i = int(np.clip(np.searchsorted(t, x), 1, t.size - 1)) if t.size > 1 else 0
    return i - 1 if t.size > 1 and abs(t[i - 1] - x) <= abs(t[i] - x) else i


def _fmt_time(t: float) -> str:
    return f"t = {t:.2f} s"


def _view_dir(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the scene towards the camera of view_init(elev, azim)."""
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _side(vec, elev: float, azim: float) -> np.ndarray:
    """Unit vector perpendicular to ``vec`` in the picture plane (to move a label off a shaft)."""
    s = np.cross(_view_dir(elev, azim), np.asarray(vec, float))
    n = np.linalg.norm(s)
    return s / n if n > 0 else np.zeros(3)


class _Layer:
    """The artists drawn for one frame on a 3D axes, removed before the next frame.

    Clearing the axes (cla) would rebuild every tick and grid line, which costs far more
    than the scene itself; the axes set-up from format_picture is kept instead.
    """

    def __init__(self, ax):
        self.ax = ax
        self.static = set(ax.get_children())

    def clear(self):
        for art in list(self.ax.get_children()):
            if art not in self.static:
                art.remove()


def _can_show() -> bool:
    return bool(os.environ.get("DISPLAY")) and matplotlib.get_backend().lower() != "agg"


def render_frame(fig, draw: Callable[[int], object], k: int, path, dpi: int = 90) -> Path:
    """Draw sample ``k`` with ``draw`` on ``fig`` and save it as a PNG at ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    draw(k)
    fig.savefig(path, dpi=dpi)
    return path


def save_animation(fig, draw: Callable[[int], object], frames: Sequence[int], path, fps: int = 15,
                   dpi: int = 85, show: bool = False) -> list[Path]:
    """Write the frames ``draw(k)`` for k in ``frames`` as a GIF at ``path`` (and an MP4 next
    to it when ffmpeg exists). With ``show`` and a display, also play them in a window."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = [int(k) for k in frames]
    fig.set_dpi(dpi)          # render at the output resolution: one layout, text caches hit
    written = []
    writers = [(path, animation.PillowWriter(fps=fps))]
    if shutil.which("ffmpeg"):
        # yuv420p (playable everywhere) needs even pixel sizes: round them down
        writers.append((path.with_suffix(".mp4"),
                        animation.FFMpegWriter(fps=fps, codec="libx264",
                                               extra_args=["-pix_fmt", "yuv420p", "-vf",
                                                           "scale=trunc(iw/2)*2:trunc(ih/2)*2"])))
    for out, writer in writers:
        # the writer's own loop, not FuncAnimation.save, which renders every frame twice
        try:
            with writer.saving(fig, str(out), dpi):
                for k in frames:
                    draw(k)
                    writer.grab_frame()
        except Exception as exc:  # noqa: BLE001
            if out == path:
                raise
            print(f"animate: no MP4 written ({exc})")   # an MP4 is a bonus, the GIF is there
            continue
        written.append(out)
    if show and _can_show():
        # a live window: FuncAnimation loops the frames until the window is closed
        anim = animation.FuncAnimation(fig, draw, frames=frames, interval=1000.0 / fps,
                                       blit=False, repeat=True)
        plt.show()
        del anim
    plt.close(fig)
    return written


# ----------------------------------------------------------------------------- satellite

_SAT_KEYS = ("name", "t", "R", "omega", "L_spin", "r_com", "l", "corner", "m0")


def _col(res, name, idx):
    return np.column_stack([np.asarray(res[f"{name}[{i}]"], float) for i in idx])


def satellite_case(res, name: str, m0: float, l: float = 0.5, corner=(1, 1, 1)) -> dict:
    """A satellite case for :func:`satellite_animation` from an fmpy result of Satellite.fmu
    that recorded ``R``, ``omega``, ``L_spin`` and ``r_com``; ``m0``, ``l`` and ``corner``
    are the parameters the run used (they are not outputs)."""
    R = np.stack([_col(res, "R", [f"{i},{j}" for j in (1, 2, 3)]) for i in (1, 2, 3)], axis=1)
    return dict(name=name, t=np.asarray(res["time"], float), R=R,
                omega=_col(res, "omega", (1, 2, 3)), L_spin=_col(res, "L_spin", (1, 2, 3)),
                r_com=_col(res, "r_com", (1, 2, 3))[0], l=float(l),
                corner=np.asarray(corner, float), m0=float(m0))


def _prepare_case(case: dict) -> dict:
    missing = [k for k in _SAT_KEYS if k not in case]
    if missing:
        raise ValueError(f"satellite case {case.get('name', '?')!r} lacks {missing}")
    t, R, omega, L_spin = _check(case["t"], case["R"], case["omega"], case["L_spin"],
                                 names=("omega", "L_spin"))
    c = dict(case, t=t, R=R, omega=omega, L_spin=L_spin,
             r_com=np.asarray(case["r_com"], float).reshape(3),
             corner=np.asarray(case["corner"], float).reshape(3),
             l=float(case["l"]), m0=float(case["m0"]))
    c["w_in"] = np.einsum("nij,nj->ni", R, omega)           # inertial angular velocity
    # points of the cube relative to the centre of mass, body frame
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    c["reach"] = float(np.max(np.linalg.norm(c["l"] / 2 * signs - c["r_com"], axis=1)))
    return c


def satellite_figure(cases: Sequence[dict], trace_fraction: float = 0.5, elev: float = 25.0,
                     azim: float | None = None, title: str | None = None, figsize=None,
                     zoom: float = 1.1):
    """The satellite scene: one 3D subplot per case, all with the same scale and view.

    Returns ``(fig, draw, n_samples)``; ``draw(k)`` draws every case at the time of sample
    k of the longest case (k < 0 counts from the end); a case that ends earlier stays at
    its last sample.
    ``azim=None`` turns the camera 60 degrees in azimuth away from the last case's
    angular momentum, so the cone that omega sweeps about L is seen open, not edge-on.
    ``trace_fraction`` is the length of the omega tip's path as a fraction of the run.
    """
    cs = [_prepare_case(c) for c in cases]
    if not cs:
        raise ValueError("no satellite cases")
    n = max(c["t"].size for c in cs)
    if azim is None:
        Lref = cs[-1]["L_spin"][0]
        azim = float(np.degrees(np.arctan2(Lref[1], Lref[0]))) - 60.0 if np.any(Lref[:2]) else -55.0
    hw = 1.3 * max(c["reach"] for c in cs)                    # one scale for every subplot
    for c in cs:
        wmax = float(np.max(np.linalg.norm(c["w_in"], axis=1)))
        Lmax = float(np.max(np.linalg.norm(c["L_spin"], axis=1)))
        c["sw"] = 0.75 * hw / wmax if wmax > 0 else 0.0        # m per rad/s
        c["sL"] = 0.95 * hw / Lmax if Lmax > 0 else 0.0        # m per N m s
        c["frame_len"] = 0.5 * c["l"] + 0.2 * hw
    ncol = len(cs)
    fig = plt.figure(figsize=figsize or (max(5.0 * ncol, 7.0), 5.8))
    # the drawing order is fixed (cube, path, frame, L, omega, mass) instead of mplot3d's
    # per-artist depth sort, which flips arrows in and out of the translucent cube
    axes = [fig.add_subplot(1, ncol, i + 1, projection="3d", computed_zorder=False)
            for i in range(ncol)]
    fig.subplots_adjust(left=0.02, right=0.96, bottom=0.14 if ncol > 1 else 0.19, top=0.86,
                        wspace=0.08)
    if title is None:
        title = "Torque-free attitude, seen from the centre of mass (inertial axes)"
    if title:
        fig.suptitle(title, fontsize=FONT["title"] + 1, y=0.985)
    handles = [
        Patch(facecolor=COLORS["cube"], edgecolor=COLORS["cube_edge"], label="cube"),
        Line2D([], [], color=COLORS["x"], lw=2, label="body frame $x_b, y_b, z_b$"),
        Line2D([], [], color=COLORS["omega"], lw=2.5, label=r"$\omega$  angular velocity (scaled)"),
        Line2D([], [], color=COLORS["trace"], lw=1.5, alpha=0.7,
               label=r"path of the $\omega$ tip (recent)"),
        Line2D([], [], color=COLORS["L"], lw=3, label=r"$L_{spin}$  angular momentum (scaled)"),
    ]
    if any(c["m0"] > 0 for c in cs):
        handles.append(Line2D([], [], color=COLORS["m0"], marker="o", ls="", ms=7,
                              label="corner mass $m_0$"))
    fig.legend(handles=handles, loc="lower center", ncol=3 if ncol > 1 else 2,
               fontsize=FONT["legend"], frameon=False, borderaxespad=0.3)

    layers = []
    for ax, c in zip(axes, cs):
        format_picture(ax, np.zeros(3), hw, elev, azim, c["name"], zoom=zoom)
        layers.append(_Layer(ax))

    t_ref = max((c["t"] for c in cs), key=len)               # k counts samples of this grid

    def draw(k: int):
        k = int(k) % n if k < 0 else min(int(k), n - 1)
        for ax, layer, c in zip(axes, layers, cs):
            layer.clear()
            # the sample of this case at the reference time (the same k on a shared grid)
            kk = _nearest(c["t"], t_ref[k])
            R = c["R"][kk]
            draw_box(ax, -R @ c["r_com"], R, c["l"])
            # the recent path of the omega arrow tip
            t = c["t"]
            lo = np.searchsorted(t, t[kk] - trace_fraction * (t[-1] - t[0]), side="left")
            tips = c["sw"] * c["w_in"][lo:kk + 1]
            if len(tips) > 1:
                ax.plot(tips[:, 0], tips[:, 1], tips[:, 2], color=COLORS["trace"], lw=1.5,
                        alpha=0.7, zorder=1)
            make_frame(ax, np.zeros(3), R, c["frame_len"], "b", linewidth=1.8,
                       fontsize=FONT["text"] - 1)
            w = c["sw"] * c["w_in"][kk]
            Lv = c["sL"] * c["L_spin"][kk]
            # L wide and under omega: in the uniform cube they are parallel
            make_arrow(ax, np.zeros(3), Lv, "$L$", COLORS["L"], linewidth=5.0, alpha=0.75,
                       label_offset=1.1, head=0.08, fontsize=FONT["text"] + 2)
            make_arrow(ax, np.zeros(3), w, r"$\omega$", COLORS["omega"], linewidth=2.2,
                       label_offset=1.0, label_shift=0.08 * hw * _side(w, elev, azim),
                       fontsize=FONT["text"] + 2)
            ax.scatter(0, 0, 0, s=14, color="k", depthshade=False)   # the centre of mass
            if c["m0"] > 0:
                p = R @ (c["l"] / 2 * c["corner"] - c["r_com"])
                ax.scatter(*p, s=60, color=COLORS["m0"], depthshade=False)
                ax.text(*(p - 0.08 * hw * _side(p, elev, azim)), "$m_0$",
                        fontsize=FONT["text"], color=COLORS["m0"], ha="center", va="center")
            ax.set_title(f"{c['name']}\n{_fmt_time(t[kk])}", fontsize=FONT["title"], pad=0)
            ax.text2D(0.02, 0.97, f"|ω| = {np.linalg.norm(c['w_in'][kk]):.3g} rad/s",
                      transform=ax.transAxes, color=COLORS["omega"], fontsize=FONT["text"],
                      va="top")
            ax.text2D(0.02, 0.91, f"|L| = {np.linalg.norm(c['L_spin'][kk]):.3g} N·m·s",
                      transform=ax.transAxes, color=COLORS["L"], fontsize=FONT["text"], va="top")
        return []

    return fig, draw, n


def satellite_frame_png(cases: Sequence[dict], k: int, path, dpi: int = 90, **kw) -> Path:
    """Draw sample ``k`` of the satellite cases and save it as a PNG."""
    fig, draw, _ = satellite_figure(cases, **kw)
    try:
        return render_frame(fig, draw, k, path, dpi=dpi)
    finally:
        plt.close(fig)


def satellite_animation(cases: Sequence[dict], path, n_frames: int = 60, fps: int = 15,
                        show: bool = False, dpi: int = 85, **kw) -> list[Path]:
    """Animate the satellite cases side by side; writes a GIF at ``path`` (and an MP4 when
    ffmpeg exists) and returns the written paths.

    Each case is a dict with ``name``, ``t`` (N,), ``R`` (N, 3, 3) body -> inertial,
    ``omega`` (N, 3) body angular velocity, ``L_spin`` (N, 3) inertial spin angular
    momentum, ``r_com`` (3,) centre of mass from the cube centre (cube frame), ``l`` edge
    length, ``corner`` (3,) signs of the corner carrying ``m0``, ``m0`` in kg.
    """
    fig, draw, n = satellite_figure(cases, **kw)
    return save_animation(fig, draw, frame_indices(n, n_frames), path, fps=fps, dpi=dpi,
                          show=show)


# ----------------------------------------------------------------------------- spinner

def spinner_figure(t, R, p_disk, radius: float, L: float, title: str = "", sphere: bool = True,
                   shadow: bool = True, elev: float = 24.0, azim: float = -60.0, figsize=(6.4, 6.4)):
    """The heavy-top scene: pivot at the origin, z up. Returns ``(fig, draw, n_samples)``."""
    t, R, p = _check(t, R, p_disk, names=("p_disk",))
    radius, L = float(radius), float(L)
    pts = np.vstack([np.zeros((1, 3)), p + radius, p - radius])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    center = (lo + hi) / 2
    hw = 0.55 * float(np.max(hi - lo))
    center[:2] = 0.0                                          # keep the pivot on the axis
    hw = max(hw, float(np.max(np.abs(np.vstack([lo[:2], hi[:2]])))) * 1.05)
    z_floor = center[2] - hw
    fig = plt.figure(figsize=figsize)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.1, top=0.93)
    handles = [
        Line2D([], [], color="k", marker="o", ls="", ms=6, label="fixed pivot (origin)"),
        Line2D([], [], color=COLORS["rod"], lw=3, label="rod (pivot → disk centre)"),
        Patch(facecolor=COLORS["disk"], edgecolor=COLORS["disk_edge"], label="disk (two halves show spin)"),
        Line2D([], [], color=COLORS["trace"], lw=1.5, label="path of the disk centre"),
    ]
    if shadow:
        handles.append(Line2D([], [], color=COLORS["shadow"], lw=1.2, label="its shadow on the floor"))
    handles.append(Line2D([], [], color=COLORS["x"], lw=2, label="inertial frame $x, y, z$"))
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=FONT["legend"], frameon=False)
    if sphere:
        u = np.linspace(0, 2 * np.pi, 37)
        v = np.linspace(0, np.pi, 19)
        sx = L * np.outer(np.cos(u), np.sin(v))
        sy = L * np.outer(np.sin(u), np.sin(v))
        sz = L * np.outer(np.ones_like(u), np.cos(v))
        sz = np.where(sz < z_floor, np.nan, sz)
    theta = np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0)))

    format_picture(ax, center, hw, elev, azim, title or " ")
    if sphere:      # the sphere the disk centre moves on, for depth
        ax.plot_wireframe(sx, sy, sz, color=COLORS["sphere"], linewidth=0.4, alpha=0.5)
    make_frame(ax, np.zeros(3), np.eye(3), 0.45 * L, "", linewidth=1.8)
    layer = _Layer(ax)                                       # the above stays, the rest moves

    def draw(k: int):
        layer.clear()
        kk = int(k) % t.size if k < 0 else min(int(k), t.size - 1)
        path = p[:kk + 1]
        if shadow and len(path) > 1:
            ax.plot(path[:, 0], path[:, 1], np.full(len(path), z_floor), color=COLORS["shadow"],
                    lw=1.0)
        if len(path) > 1:
            ax.plot(path[:, 0], path[:, 1], path[:, 2], color=COLORS["trace"], lw=1.5)
        c = p[kk]
        ax.plot([0, c[0]], [0, c[1]], [0, c[2]], color=COLORS["rod"], lw=3, solid_capstyle="round")
        draw_disk(ax, c, R[kk], radius, color2=COLORS["disk2"])
        ax.scatter(0, 0, 0, s=40, color="k", depthshade=False)
        ttl = (f"{title}\n" if title else "") + f"{_fmt_time(t[kk])}    θ = {theta[kk]:.1f}°"
        ax.set_title(ttl, fontsize=FONT["title"], pad=0)
        return []

    return fig, draw, t.size


def spinner_frame_png(t, R, p_disk, k: int, path, radius: float, L: float, dpi: int = 90,
                      **kw) -> Path:
    """Draw sample ``k`` of the spinner and save it as a PNG."""
    fig, draw, _ = spinner_figure(t, R, p_disk, radius, L, **kw)
    try:
        return render_frame(fig, draw, k, path, dpi=dpi)
    finally:
        plt.close(fig)


def spinner_animation(t, R, p_disk, path, radius: float, L: float, n_frames: int = 60,
                      fps: int = 15, show: bool = False, title: str = "", dpi: int = 85,
                      **kw) -> list[Path]:
    """Animate the heavy top: pivot at the origin, the rod, the disk oriented by ``R``
    (body z = symmetry axis) at ``p_disk`` and the path of the disk centre so far.
    Writes a GIF at ``path`` (and an MP4 when ffmpeg exists); returns the written paths."""
    fig, draw, n = spinner_figure(t, R, p_disk, radius, L, title=title, **kw)
    return save_animation(fig, draw, frame_indices(n, n_frames), path, fps=fps, dpi=dpi,
                          show=show)
