"""Thumbnails: PNG previews of the oriented (printed) part for the G-code header.

PrusaSlicer's form, which OctoPrint (PrusaSlicer thumbnail plugin), Moonraker (Mainsail, Fluidd, KlipperScreen)
and PrusaLink read::

    ; thumbnail begin 220x124 5632
    ; iVBORw0KGgo…            (base64 of the PNG, 78 characters a line)
    ; thumbnail end

`printer.thumbnails` lists the sizes, PrusaSlicer-style: "16x16,220x124" ("" = none; a "/PNG" suffix is
accepted, other formats are not written).

The renderer is numpy only: an orthographic view from the front-left and above (like PrusaSlicer's
thumbnail camera), back faces culled, Lambert shading of two lights plus ambient, a z-buffer resolved over
every (triangle, pixel) candidate pair at once, rendered `supersample`× larger and averaged down, on a
transparent background. The PNG is written here (RGBA, 8 bit, filter 0, zlib level 9, no time or software
chunk), so the same mesh gives the same bytes.
"""

from __future__ import annotations

import base64
import re
import struct
import zlib
from collections.abc import Sequence

import numpy as np

from holeopt.errors import UserError

#: largest thumbnail side, px (PrusaSlicer allows up to 2048; hosts show a few hundred)
MAX_SIDE = 1024
#: base64 characters per comment line (PrusaSlicer's GCodeThumbnails: max_row_length)
ROW_LENGTH = 78
#: (R, G, B) of the part, 0–1 (an orange like PrusaSlicer's default filament colour)
PART_RGB = np.array([0.93, 0.45, 0.12])
#: from the part towards the eye (x right, y back, z up): front-left, above
VIEW_FROM = np.array([-0.55, -1.0, 0.85])
#: (direction towards the light, weight); ambient is what is left of 1
LIGHTS = ((np.array([-0.3, -0.6, 1.0]), 0.55), (np.array([1.0, -0.4, 0.3]), 0.2))
AMBIENT = 0.28
#: supersampling renders at most this many pixels a side before averaging down (speed: ~0.1 s at 480)
SUPERSAMPLED_SIDE = 480

_SIZE_RE = re.compile(r"^\s*(\d+)\s*x\s*(\d+)\s*(?:/\s*(\w+))?\s*$", re.I)


def parse_sizes(text: str, where: str = "printer.thumbnails") -> tuple[tuple[int, int], ...]:
    """'16x16,220x124' -> ((16, 16), (220, 124)); '' -> (). UserError for anything else."""
    if not text.strip():
        return ()
    sizes = []
    for item in text.split(","):
        match = _SIZE_RE.match(item)
        if not match:
            raise UserError(f"{where} = {text!r}: write sizes as WIDTHxHEIGHT separated by commas, e.g. \"16x16,220x124\"")
        fmt = (match.group(3) or "PNG").upper()
        if fmt != "PNG":
            raise UserError(f"{where} = {text!r}: only PNG thumbnails are written, not {fmt}")
        w, h = int(match.group(1)), int(match.group(2))
        if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
            raise UserError(f"{where} = {text!r}: each side must be 1 to {MAX_SIDE} pixels")
        sizes.append((w, h))
    return tuple(sizes)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _view_basis() -> np.ndarray:
    """(3, 3) rows: screen right, screen up, towards the eye (z up stays up on screen)."""
    eye = _unit(VIEW_FROM)
    right = _unit(np.cross(np.array([0.0, 0.0, 1.0]), eye))
    up = np.cross(eye, right)
    return np.stack([right, up, eye])


def render(vertices: np.ndarray, faces: np.ndarray, width: int, height: int, supersample: int | None = None) -> np.ndarray:
    """(height, width, 4) uint8 RGBA image of the mesh (vertices (V, 3) mm, faces (F, 3) indices),
    fitted to the image with a small margin; background transparent."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.intp).reshape(-1, 3)
    s = supersample or max(1, min(4, SUPERSAMPLED_SIDE // max(width, height)))
    wp, hp = width * s, height * s
    rgba = np.zeros((hp, wp, 4), dtype=np.float32)
    if len(faces) == 0:
        return np.zeros((height, width, 4), dtype=np.uint8)
    basis = _view_basis()
    view = vertices @ basis.T  # (V, 3): screen x, screen y, depth (larger = nearer)
    tri = view[faces]  # (F, 3, 3)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # view frame
    front = normal[:, 2] > 1e-12  # facing the eye (outward normals of a closed part)
    lo, hi = view[:, :2].min(axis=0), view[:, :2].max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    scale = 0.92 * min(wp / span[0], hp / span[1])
    centre = (lo + hi) / 2.0
    tri, normal = tri[front], normal[front]
    px = (tri[:, :, 0] - centre[0]) * scale + wp / 2.0  # (T, 3) pixel columns
    py = hp / 2.0 - (tri[:, :, 1] - centre[1]) * scale  # (T, 3) pixel rows (down)
    depth = tri[:, :, 2]

    # shade per triangle: two lights + ambient, in the world frame
    n_world = normal @ basis
    n_world /= np.linalg.norm(n_world, axis=1, keepdims=True)
    light = np.full(len(tri), AMBIENT)
    for direction, weight in LIGHTS:
        light += weight * np.clip(n_world @ _unit(direction), 0.0, None)
    colour = np.clip(light[:, None] * PART_RGB[None, :], 0.0, 1.0)  # (T, 3)

    # scanlines: each triangle's rows of pixel centres, the span of the row inside it, its pixels
    ytop = np.clip(np.ceil(py.min(axis=1) - 0.5).astype(np.intp), 0, hp)
    ybot = np.clip(np.floor(py.max(axis=1) - 0.5).astype(np.intp) + 1, 0, hp)
    rows = np.maximum(ybot - ytop, 0)
    r_tri = np.repeat(np.arange(len(tri)), rows)
    iy = ytop[r_tri] + np.arange(len(r_tri)) - np.repeat(np.cumsum(rows) - rows, rows)
    cy = iy + 0.5
    left = np.full(len(r_tri), np.inf)
    right = np.full(len(r_tri), -np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        xi, yi, xj, yj = px[r_tri, i], py[r_tri, i], px[r_tri, j], py[r_tri, j]
        crosses = (np.minimum(yi, yj) <= cy) & (cy <= np.maximum(yi, yj)) & (yi != yj)
        x = xi + (cy - yi) * (xj - xi) / np.where(yi != yj, yj - yi, 1.0)
        left = np.where(crosses, np.minimum(left, x), left)
        right = np.where(crosses, np.maximum(right, x), right)
    xa = np.clip(np.ceil(np.where(np.isfinite(left), left, 0.0) - 0.5), 0, wp).astype(np.intp)
    xb = np.clip(np.floor(np.where(np.isfinite(right), right, -1.0) - 0.5) + 1, 0, wp).astype(np.intp)
    span = np.maximum(xb - xa, 0)
    p_row = np.repeat(np.arange(len(r_tri)), span)
    ix = xa[p_row] + np.arange(len(p_row)) - np.repeat(np.cumsum(span) - span, span)
    t = r_tri[p_row]

    # depth on the triangle's plane: z = z0 + gx (x − x0) + gy (y − y0)
    ux, uy, uz = px[:, 1] - px[:, 0], py[:, 1] - py[:, 0], depth[:, 1] - depth[:, 0]
    vx, vy, vz = px[:, 2] - px[:, 0], py[:, 2] - py[:, 0], depth[:, 2] - depth[:, 0]
    area = ux * vy - uy * vx
    area = np.where(np.abs(area) > 1e-12, area, np.inf)
    gx, gy = (uz * vy - vz * uy) / area, (vz * ux - uz * vx) / area
    z = (depth[t, 0] + gx[t] * (ix + 0.5 - px[t, 0]) + gy[t] * (iy[p_row] + 0.5 - py[t, 0])).astype(np.float32)

    # z-buffer: the nearest candidate of each pixel
    pixel = iy[p_row] * wp + ix
    nearest = np.full(wp * hp, -np.inf, dtype=np.float32)
    np.maximum.at(nearest, pixel, z)
    win = z >= nearest[pixel]
    flat = rgba.reshape(-1, 4)
    flat[pixel[win], :3] = colour[t[win]]
    flat[pixel[win], 3] = 1.0

    # average down (premultiplied alpha), to 8 bit
    if s > 1:
        rgba[..., :3] *= rgba[..., 3:]
        rgba = rgba.reshape(height, s, width, s, 4).mean(axis=(1, 3))
        rgba[..., :3] /= np.maximum(rgba[..., 3:], 1e-12)
    out = rgba
    return np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)


def png_bytes(rgba: np.ndarray) -> bytes:
    """PNG file bytes of an (H, W, 4) uint8 image: IHDR, one IDAT (filter 0, zlib level 9), IEND."""
    rgba = np.ascontiguousarray(rgba, dtype=np.uint8)
    h, w = rgba.shape[:2]
    raw = np.zeros((h, w * 4 + 1), dtype=np.uint8)  # each row: filter byte 0, then RGBA
    raw[:, 1:] = rgba.reshape(h, w * 4)

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0)  # 8 bit, RGBA, deflate, filter 0, no interlace
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw.tobytes(), 9)) + chunk(b"IEND", b"")


def thumbnail_pngs(vertices: np.ndarray, faces: np.ndarray, sizes: Sequence[tuple[int, int]]) -> list[tuple[int, int, bytes]]:
    """[(width, height, PNG bytes)] of the mesh for each size."""
    return [(w, h, png_bytes(render(vertices, faces, w, h))) for w, h in sizes]


def gcode_block(width: int, height: int, png: bytes) -> list[str]:
    """The comment lines of one thumbnail in PrusaSlicer's form (base64, ROW_LENGTH characters a line)."""
    data = base64.b64encode(png).decode("ascii")
    rows = [data[i : i + ROW_LENGTH] for i in range(0, len(data), ROW_LENGTH)]
    return [f"; thumbnail begin {width}x{height} {len(data)}", *[f"; {row}" for row in rows], "; thumbnail end", ";"]
