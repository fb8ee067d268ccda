"""The FMUs' icons: a small picture of each body, drawn with numpy and written as PNG by zlib.

Build-time only (not bundled into the FMUs). The base install has no plotting library, so the
shapes are rasterised here: every shape is a test "is this point inside" evaluated on a grid
of SUPERSAMPLE x SUPERSAMPLE points per pixel, whose mean is the pixel's coverage, composited
"over" what is already drawn (premultiplied alpha). Only additions, multiplications and
comparisons of float64 decide a pixel, and the PNG is one IDAT of zlib's level-9 stream with no
time or text chunk, so the same sources give the same bytes.
"""
from __future__ import annotations

import math
import struct
import zlib

import numpy as np

SIZE = 128               # pixels, square; FMI checkers recommend at least 100 x 100
SUPERSAMPLE = 4          # samples per pixel along each axis: 16 per pixel

INK = (0.13, 0.16, 0.20)          # outlines on the bodies' light faces
STROKE = (0.40, 0.44, 0.52)       # free-standing lines: visible on light and dark backgrounds


def png(rgba: np.ndarray) -> bytes:
    """PNG bytes of an (h, w, 4) uint8 RGBA image: 8-bit colour type 6, filter 0 on every row
    (PNG specification, ISO/IEC 15948, sec. 11.2 and 9.2)."""
    if rgba.dtype != np.uint8 or rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"need an (h, w, 4) uint8 array, got {rgba.dtype} {rgba.shape}")
    h, w, _ = rgba.shape

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    rows = np.concatenate([np.zeros((h, 1), np.uint8), rgba.reshape(h, w * 4)], axis=1)
    return (b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows.tobytes(), 9))
            + chunk(b"IEND", b""))


class Canvas:
    """A transparent square of SIZE pixels; coordinates in pixels, y down, (0, 0) the top left
    corner of the top left pixel."""

    def __init__(self, size: int = SIZE, supersample: int = SUPERSAMPLE):
        self.size, self.ss = size, supersample
        n = size * supersample
        centres = (np.arange(n) + 0.5) / supersample
        self.x, self.y = np.meshgrid(centres, centres)
        self.rgb = np.zeros((size, size, 3))      # premultiplied by alpha
        self.alpha = np.zeros((size, size))

    def paint(self, inside: np.ndarray, color, opacity: float = 1.0):
        """Composite ``color`` over the picture where the boolean sample mask ``inside`` holds."""
        s, ss = self.size, self.ss
        cover = inside.reshape(s, ss, s, ss).mean(axis=(1, 3)) * opacity
        self.rgb = np.asarray(color, float) * cover[..., None] + self.rgb * (1.0 - cover[..., None])
        self.alpha = cover + self.alpha * (1.0 - cover)

    # --- shapes: boolean masks of the sample grid ------------------------------------------
    def polygon(self, points) -> np.ndarray:
        """Inside a convex polygon (either orientation)."""
        p = np.asarray(points, float)
        q = np.roll(p, -1, axis=0)
        area = float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))
        sign = 1.0 if area >= 0 else -1.0
        inside = np.ones_like(self.x, dtype=bool)
        for (x0, y0), (x1, y1) in zip(p, q):
            inside &= sign * ((x1 - x0) * (self.y - y0) - (y1 - y0) * (self.x - x0)) >= 0.0
        return inside

    def ellipse(self, cx, cy, a, b, angle: float = 0.0) -> np.ndarray:
        """Inside the ellipse of semi-axes a (along ``angle``, radians from +x) and b."""
        c, s = math.cos(angle), math.sin(angle)
        u = (self.x - cx) * c + (self.y - cy) * s
        v = -(self.x - cx) * s + (self.y - cy) * c
        return (u / a) ** 2 + (v / b) ** 2 <= 1.0

    def segment(self, p0, p1, width: float) -> np.ndarray:
        """A stroke of ``width`` from p0 to p1 with round ends."""
        (x0, y0), (x1, y1) = p0, p1
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((self.x - x0) * dx + (self.y - y0) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        return (self.x - x0 - t * dx) ** 2 + (self.y - y0 - t * dy) ** 2 <= (width / 2) ** 2

    def outline(self, points, width: float) -> np.ndarray:
        """The closed polyline through ``points``, stroked."""
        mask = np.zeros_like(self.x, dtype=bool)
        for p0, p1 in zip(points, list(points[1:]) + [points[0]]):
            mask |= self.segment(p0, p1, width)
        return mask

    def arrow(self, p0, p1, width: float, head: float) -> np.ndarray:
        """A stroke from p0 to p1 ending in a triangular head of length ``head`` at p1."""
        (x0, y0), (x1, y1) = p0, p1
        length = math.hypot(x1 - x0, y1 - y0)
        ux, uy = (x1 - x0) / length, (y1 - y0) / length
        bx, by = x1 - head * ux, y1 - head * uy
        tip = [(x1, y1), (bx - 0.55 * head * uy, by + 0.55 * head * ux),
               (bx + 0.55 * head * uy, by - 0.55 * head * ux)]
        return self.segment(p0, (bx, by), width) | self.polygon(tip)

    def rgba(self) -> np.ndarray:
        """The picture as (SIZE, SIZE, 4) uint8, straight (not premultiplied) alpha."""
        alpha = self.alpha
        safe = np.where(alpha > 0.0, alpha, 1.0)
        rgb = np.where(alpha[..., None] > 0.0, self.rgb / safe[..., None], 0.0)
        out = np.concatenate([rgb, alpha[..., None]], axis=2)
        return np.rint(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)


def _shade(color, light: float):
    """``color`` lit by a factor in [0, 1] (0.35 ambient, the rest diffuse)."""
    k = 0.35 + 0.65 * max(0.0, light)
    return tuple(min(1.0, c * k + 0.08) for c in color)


def satellite(c: Canvas) -> None:
    """The cube in an axonometric view, its corner mass on the corner (1, 1, 1), an orbit around."""
    az, el = math.radians(35.0), math.radians(24.0)
    # view: rotate about z by az, then tilt by el; screen x right, y down, depth towards the viewer
    def view(p):
        x, y, z = p
        x1, y1 = x * math.cos(az) - y * math.sin(az), x * math.sin(az) + y * math.cos(az)
        depth = y1 * math.cos(el) - z * math.sin(el)
        up = y1 * math.sin(el) + z * math.cos(el)
        return x1, up, -depth
    scale, cx, cy = 30.0, 62.0, 68.0

    def screen(p):
        x, up, _ = view(p)
        return (cx + scale * x, cy - scale * up)

    orbit = (c.ellipse(64, 70, 60, 17, math.radians(-12)) & ~c.ellipse(64, 70, 56.5, 14.2, math.radians(-12)))
    c.paint(orbit & (c.y < 70 - 0.21 * (c.x - 64)), (0.35, 0.55, 0.85), 0.8)
    light = np.array([-0.4, -0.5, 0.77])
    faces = [((0, 0, 1), [(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]),
             ((1, 0, 0), [(1, -1, -1), (1, 1, -1), (1, 1, 1), (1, -1, 1)]),
             ((0, -1, 0), [(-1, -1, -1), (1, -1, -1), (1, -1, 1), (-1, -1, 1)]),
             ((-1, 0, 0), [(-1, -1, -1), (-1, 1, -1), (-1, 1, 1), (-1, -1, 1)]),
             ((0, 1, 0), [(-1, 1, -1), (1, 1, -1), (1, 1, 1), (-1, 1, 1)])]
    body = (0.78, 0.80, 0.84)
    for normal, corners in faces:
        if view(normal)[2] <= 0.0:        # facing away
            continue
        pts = [screen(p) for p in corners]
        c.paint(c.polygon(pts), _shade(body, float(np.dot(normal, light))))
        c.paint(c.outline(pts, 1.6), INK)
    # the corner mass m0, a small ball with a highlight
    mx, my = screen((1, 1, 1))
    c.paint(c.ellipse(mx, my, 10.5, 10.5), (0.72, 0.12, 0.10))
    c.paint(c.ellipse(mx - 3.2, my - 3.4, 4.0, 3.2), (1.0, 0.62, 0.55), 0.85)
    c.paint(c.ellipse(mx, my, 10.5, 10.5) & ~c.ellipse(mx, my, 9.2, 9.2), INK)
    c.paint(orbit & (c.y >= 70 - 0.21 * (c.x - 64)), (0.35, 0.55, 0.85), 0.9)


def spinner(c: Canvas) -> None:
    """The disk on its rod, tilted from the vertical, over the fixed pivot; a spin arrow."""
    px, py = 46.0, 104.0                               # the pivot
    tilt = math.radians(28.0)
    length = 66.0
    ux, uy = math.sin(tilt), -math.cos(tilt)           # along the rod, up and to the right
    dx, dy = px + length * ux, py + length * uy        # the disk's centre
    # the ground and the pivot's support
    c.paint(c.polygon([(px - 9, py + 9), (px + 9, py + 9), (px, py)]), (0.45, 0.47, 0.52))
    c.paint(c.segment((px - 22, py + 10), (px + 22, py + 10), 2.4), STROKE)
    for k in range(-2, 3):
        x = px + 9.0 * k
        c.paint(c.segment((x, py + 11), (x - 5, py + 16), 1.6), STROKE)
    c.paint(c.segment((px, py), (dx, dy), 4.0), STROKE)
    c.paint(c.ellipse(px, py, 4.2, 4.2), (0.30, 0.33, 0.40))
    # the disk, seen obliquely: its rim is an ellipse whose short axis lies along the rod
    angle = math.atan2(uy, ux) + math.pi / 2
    a, b = 38.0, 12.0
    c.paint(c.ellipse(dx + 2.0 * ux, dy + 2.0 * uy, a, b, angle), (0.20, 0.36, 0.62))
    c.paint(c.ellipse(dx, dy, a, b, angle), (0.36, 0.58, 0.90))
    c.paint(c.ellipse(dx - 0.6 * ux, dy - 0.6 * uy, a * 0.62, b * 0.55, angle), (0.55, 0.74, 0.97), 0.7)
    c.paint(c.ellipse(dx, dy, a, b, angle) & ~c.ellipse(dx, dy, a - 1.6, b - 1.6, angle), INK)
    c.paint(c.segment((dx, dy), (dx + 9 * ux, dy + 9 * uy), 4.0), INK)
    # the spin: an arc above the disk with an arrow head
    ax, ay = dx + 20 * ux, dy + 20 * uy
    ring = c.ellipse(ax, ay, 17, 6, angle) & ~c.ellipse(ax, ay, 14.6, 3.8, angle)
    along = (c.x - ax) * ux + (c.y - ay) * uy
    across = (c.x - ax) * math.cos(angle) + (c.y - ay) * math.sin(angle)
    c.paint(ring & (along < 0.5) & (across < 8.0), (0.80, 0.25, 0.15))
    hx, hy = ax + 9.0 * math.cos(angle) - 2.0 * ux, ay + 9.0 * math.sin(angle) - 2.0 * uy
    c.paint(c.polygon([(hx + 7 * math.cos(angle), hy + 7 * math.sin(angle)),
                       (hx - 4 * ux, hy - 4 * uy), (hx + 5 * ux, hy + 5 * uy)]), (0.80, 0.25, 0.15))


def detumbler(c: Canvas) -> None:
    """A controller block: omega in, tau out, its law drawn inside (a gain of negative slope
    that saturates at the torque limit)."""
    x0, y0, x1, y1 = 30.0, 30.0, 98.0, 98.0
    r = 9.0
    block = (c.polygon([(x0 + r, y0), (x1 - r, y0), (x1 - r, y1), (x0 + r, y1)])
             | c.polygon([(x0, y0 + r), (x1, y0 + r), (x1, y1 - r), (x0, y1 - r)]))
    for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x1 - r, y1 - r), (x0 + r, y1 - r)):
        block |= c.ellipse(cx, cy, r, r)
    inner = (c.polygon([(x0 + r, y0 + 2.5), (x1 - r, y0 + 2.5), (x1 - r, y1 - 2.5), (x0 + r, y1 - 2.5)])
             | c.polygon([(x0 + 2.5, y0 + r), (x1 - 2.5, y0 + r), (x1 - 2.5, y1 - r), (x0 + 2.5, y1 - r)]))
    for cx, cy in ((x0 + r, y0 + r), (x1 - r, y0 + r), (x1 - r, y1 - r), (x0 + r, y1 - r)):
        inner |= c.ellipse(cx, cy, r - 2.5, r - 2.5)
    c.paint(block, STROKE)
    c.paint(inner, (0.93, 0.95, 0.98))
    mid = 0.5 * (y0 + y1)
    c.paint(c.arrow((4.0, mid), (x0 - 1.0, mid), 3.2, 9.0), STROKE)        # omega in
    c.paint(c.arrow((x1 + 1.0, mid), (124.0, mid), 3.2, 9.0), (0.80, 0.25, 0.15))   # tau out
    # the law: axes, then tau = -K omega between the limits +-tau_max
    cx, cy = 64.0, mid
    c.paint(c.segment((x0 + 9, cy), (x1 - 9, cy), 1.3) | c.segment((cx, y0 + 9), (cx, y1 - 9), 1.3),
            (0.55, 0.58, 0.63))
    knee, limit = 11.0, 16.0
    law = (c.segment((x0 + 10, cy - limit), (cx - knee, cy - limit), 3.4)
           | c.segment((cx - knee, cy - limit), (cx + knee, cy + limit), 3.4)
           | c.segment((cx + knee, cy + limit), (x1 - 10, cy + limit), 3.4))
    c.paint(law, (0.20, 0.36, 0.62))


DRAW = {"Satellite": satellite, "Spinner": spinner, "Detumbler": detumbler}


def icon(model: str) -> bytes:
    """The PNG icon (SIZE x SIZE, RGBA) of a model: "Satellite", "Spinner" or "Detumbler"."""
    try:
        draw = DRAW[model]
    except KeyError:
        raise ValueError(f"no icon for the model {model!r}: there are {', '.join(DRAW)}") from None
    canvas = Canvas()
    draw(canvas)
    return png(canvas.rgba())


def main(argv=None) -> int:
    """Write each model's icon into a folder (to look at them): ``python -m rigidfmu_build.icon DIR``."""
    import argparse
    from pathlib import Path
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("dest", type=Path)
    args = parser.parse_args(argv)
    args.dest.mkdir(parents=True, exist_ok=True)
    for model in DRAW:
        (args.dest / f"{model}.png").write_bytes(icon(model))
        print(args.dest / f"{model}.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
