"""The 3D pictures of scenarios/assignment/animate.py, drawn from real FMU output.

Short runs through fmpy; frames are rendered to PNG and checked for content (not blank,
the cube's and the disk's colours present, the scene moves); short GIFs are checked for
their frame count and size.
"""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageSequence

from rigidfmu_scenarios.assignment import animate as A
from fmu_run import mat, simulate, vec

SAT_OUT = ([f"R[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)]
           + [f"omega[{i}]" for i in (1, 2, 3)] + [f"L_spin[{i}]" for i in (1, 2, 3)]
           + [f"r_com[{i}]" for i in (1, 2, 3)])
SPIN_OUT = [f"R[{i},{j}]" for i in (1, 2, 3) for j in (1, 2, 3)] + [f"p_disk[{i}]" for i in (1, 2, 3)]


@pytest.fixture(scope="module")
def sat_cases(satellite_fmu):
    cases = []
    for m0 in (0.0, 0.1):
        res = simulate(satellite_fmu, 4.0, 0.1, start={"m0": m0}, outputs=SAT_OUT)
        case = A.satellite_case(res, f"m0 = {m0:g} kg", m0)
        # the converter reads the result the way the tests' helpers do
        assert np.array_equal(case["R"], mat(res, "R"))
        assert np.array_equal(case["omega"], vec(res, "omega"))
        cases.append(case)
    return cases


@pytest.fixture(scope="module")
def spin(spinner_fmu):
    res = simulate(spinner_fmu, 4.0, 0.05, outputs=SPIN_OUT)
    return dict(t=res["time"], R=mat(res, "R"), p_disk=vec(res, "p_disk"), radius=1.0, L=2.0)


# ----------------------------------------------------------------------------- pixel checks

def _pixels(path):
    im = Image.open(path).convert("RGB")
    rgb = np.asarray(im).astype(int)
    hsv = np.asarray(im.convert("HSV")).astype(float)
    return rgb, hsv[..., 0] * 360 / 255, hsv[..., 1] / 255


def _hue_fraction(path, lo, hi, s_min):
    """Fraction of the pixels whose hue (degrees) is in [lo, hi] with saturation >= s_min."""
    _, h, s = _pixels(path)
    return float(np.mean((h >= lo) & (h <= hi) & (s >= s_min)))


def _not_blank(path):
    rgb, _, _ = _pixels(path)
    assert rgb.std() > 10, f"{path} is nearly uniform"
    background = np.all(rgb >= 235, axis=-1)        # white figure and the light 3D panes
    ink = 1 - background.mean()
    assert 0.04 < ink < 0.6, f"{path}: {ink:.1%} of the pixels are drawn"


def _moved(a, b):
    ra, rb = _pixels(a)[0], _pixels(b)[0]
    assert ra.shape == rb.shape
    return float(np.mean(np.any(np.abs(ra - rb) > 30, axis=-1)))


# cube #8fb3de: hue about 213 deg; disk halves: gold #f2b705 (45 deg), sienna #a0522d (19 deg);
# the angular momentum arrow orange #ff7f0e (28 deg); omega purple #9467bd (271 deg)
CUBE_HUE, GOLD_HUE, SIENNA_HUE = (200, 225, 0.15), (35, 55, 0.5), (10, 28, 0.4)


def test_satellite_frames_show_cube_and_arrows(sat_cases, tmp_path):
    first = A.satellite_frame_png(sat_cases, 0, tmp_path / "sat_first.png")
    last = A.satellite_frame_png(sat_cases, -1, tmp_path / "sat_last.png")
    for p in (first, last):
        assert p.is_file()
        _not_blank(p)
        assert _hue_fraction(p, *CUBE_HUE) > 0.005, "the cubes' faces are missing"
        assert _hue_fraction(p, 20, 35, 0.6) > 0.0005, "the angular momentum arrow is missing"
        assert _hue_fraction(p, 255, 290, 0.2) > 0.0005, "the omega arrow is missing"
        with Image.open(p) as im:
            w, h = im.size
        assert w > 1.5 * h                           # two cases side by side
    assert _moved(first, last) > 0.005, "the satellites did not turn between t = 0 and 4 s"


def test_spinner_frames_show_disk_and_trace(spin, tmp_path):
    first = A.spinner_frame_png(spin["t"], spin["R"], spin["p_disk"], 0, tmp_path / "spin_first.png",
                                spin["radius"], spin["L"], title="heavy top")
    # the disk may be edge-on at the end: look along its axis there
    n = spin["R"][-1][:, 2]
    elev, azim = np.degrees(np.arcsin(n[2])), np.degrees(np.arctan2(n[1], n[0]))
    last = A.spinner_frame_png(spin["t"], spin["R"], spin["p_disk"], -1, tmp_path / "spin_last.png",
                               spin["radius"], spin["L"], elev=elev, azim=azim)
    for p in (first, last):
        _not_blank(p)
        disk = _hue_fraction(p, *GOLD_HUE) + _hue_fraction(p, *SIENNA_HUE)
        assert disk > 0.002, f"{p.name}: the disk is missing ({disk:.2%} of the pixels)"
    # the path of the disk centre (purple) is drawn only once the top has moved
    assert _hue_fraction(last, 255, 290, 0.2) > _hue_fraction(first, 255, 290, 0.2) + 0.001
    assert _moved(first, last) > 0.005


def test_satellite_gif(sat_cases, tmp_path):
    out = A.satellite_animation(sat_cases, tmp_path / "sat.gif", n_frames=8, fps=8)
    gif = tmp_path / "sat.gif"
    assert out[0] == gif and gif.is_file()
    assert all(p.is_file() and p.stat().st_size > 0 for p in out)
    with Image.open(gif) as im:
        frames = [f.copy() for f in ImageSequence.Iterator(im)]
    assert len(frames) == 8
    assert 0 < gif.stat().st_size < 3e6 * 8 / 60     # on course for < 3 MB at 60 frames
    assert np.asarray(frames[0].convert("RGB")).std() > 10


def test_spinner_gif(spin, tmp_path):
    gif = tmp_path / "sub" / "spin.gif"                # missing folders are created
    out = A.spinner_animation(spin["t"], spin["R"], spin["p_disk"], gif, spin["radius"], spin["L"],
                              n_frames=8, fps=8, title="heavy top")
    assert out[0] == gif and gif.stat().st_size > 0
    with Image.open(gif) as im:
        assert sum(1 for _ in ImageSequence.Iterator(im)) == 8


def test_show_without_display_does_not_block(spin, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    out = A.spinner_animation(spin["t"][:5], spin["R"][:5], spin["p_disk"][:5], tmp_path / "s.gif",
                              spin["radius"], spin["L"], n_frames=10, show=True)
    with Image.open(out[0]) as im:                      # fewer samples than frames asked for
        assert sum(1 for _ in ImageSequence.Iterator(im)) == 5


# ----------------------------------------------------------------------------- the pieces

def test_frame_indices():
    k = A.frame_indices(201, 60)
    assert len(k) == 60 and k[0] == 0 and k[-1] == 200 and np.all(np.diff(k) > 0)
    assert list(A.frame_indices(5, 60)) == [0, 1, 2, 3, 4]
    assert list(A.frame_indices(1, 8)) == [0]
    with pytest.raises(ValueError):
        A.frame_indices(0, 8)


def test_primitives_and_equal_scaling():
    import matplotlib.pyplot as plt
    fig = plt.figure()
    ax = fig.add_subplot(projection="3d")
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    box = A.draw_box(ax, (0.1, 0, 0), R, 0.5)
    arrows = A.make_frame(ax, np.zeros(3), R, 0.4, "b")
    assert [t.get_text() for _, t in arrows] == ["$x_{b}$", "$y_{b}$", "$z_{b}$"]
    disk = A.draw_disk(ax, (0, 0, 1), R, 0.3, color2="k")
    A.format_picture(ax, (1.0, -2.0, 0.5), 0.75, title="t")
    fig.canvas.draw()                                    # 3D collections project when drawn
    assert len(box.get_paths()) == 6                     # six faces
    assert len(disk.get_paths()) == 2                    # two halves
    lims = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
    assert np.allclose(lims[:, 1] - lims[:, 0], 1.5) and np.allclose(lims.mean(axis=1), (1, -2, 0.5))
    assert np.allclose(ax.get_box_aspect() / ax.get_box_aspect()[0], 1)
    assert ax.get_xlabel() == "x (m)" and ax.get_zlabel() == "z (m)"
    plt.close(fig)


def test_bad_shapes_are_named(sat_cases, spin, tmp_path):
    bad = dict(sat_cases[0], omega=sat_cases[0]["omega"][:-1])
    with pytest.raises(ValueError, match="omega"):
        A.satellite_frame_png([bad], 0, tmp_path / "x.png")
    with pytest.raises(ValueError, match="lacks"):
        A.satellite_frame_png([{"name": "empty"}], 0, tmp_path / "x.png")
    with pytest.raises(ValueError, match="p_disk"):
        A.spinner_frame_png(spin["t"], spin["R"], spin["p_disk"][:, :2], 0, tmp_path / "x.png",
                            1.0, 2.0)


def test_a_failing_ffmpeg_leaves_the_gif(spin, tmp_path, monkeypatch, capsys):
    # where ffmpeg is "found" but cannot run, the MP4 is skipped with a message, the GIF stays
    monkeypatch.setattr(A.shutil, "which", lambda name: "/nonexistent/ffmpeg")
    monkeypatch.setitem(A.matplotlib.rcParams, "animation.ffmpeg_path", "/nonexistent/ffmpeg")
    out = A.spinner_animation(spin["t"], spin["R"], spin["p_disk"], tmp_path / "s.gif",
                              spin["radius"], spin["L"], n_frames=3)
    assert out == [tmp_path / "s.gif"] and out[0].stat().st_size > 0
    assert "no MP4" in capsys.readouterr().out
