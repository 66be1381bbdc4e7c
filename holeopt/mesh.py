"""Triangle meshes: STL loading, vertex welding, edge/facet adjacency.

Facet order is always the STL's order, so facet indices can be reported to users.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from holeopt.errors import UserError

#: welding tolerance relative to the bounding-box diagonal (float32 STL coordinates carry ~6e-8)
WELD_RELATIVE_TOLERANCE = 1e-6
#: a facet whose area is below this fraction of diag**2 counts as degenerate
DEGENERATE_RELATIVE_AREA = 1e-12
#: a part larger than this in any direction is refused: no printer is that big, the STL is in other units, mm
MAX_PART_SIZE = 10_000.0
#: record layout of a binary STL: normal, three corners (float32), attribute byte count
_RECORD = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
#: signatures of files that are often renamed to .stl by mistake -> what they are
_NOT_STL = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"PK\x03\x04", "a ZIP archive (a 3MF project is one: open it in a slicer and export an STL)"),
    (b"\x1f\x8b", "a gzip archive (unpack it first)"),
    (b"%PDF", "a PDF document"),
    (b"GCDE", "a binary G-code file"),
    (b"\xff\xfe", "UTF-16 text (save it as an ASCII or binary STL)"),
    (b"\xfe\xff", "UTF-16 text (save it as an ASCII or binary STL)"),
)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A welded triangle mesh with adjacency.

    Attributes:
        vertices: (V, 3) float64, mm.
        faces: (F, 3) int64 vertex indices, in STL facet order.
        normals: (F, 3) float64 unit normals from the winding (zero for degenerate facets).
        areas: (F,) float64 facet areas, mm².
        edges: (E, 2) int64 vertex index pairs, each row sorted ascending, unique.
        face_edges: (F, 3) int64 edge index of facet edge (v0,v1), (v1,v2), (v2,v0); -1 on degenerate facets.
        edge_faces: (E, 2) int64 the first two facets using each edge, -1 where absent.
        edge_face_count: (E,) int64 how many facets use each edge (2 on a closed manifold).
        valid: (F,) bool, False for degenerate (zero-area) facets; their normals are zero. Slivers with
            three distinct vertices still take part in adjacency so the topology stays closed; facets
            with a repeated vertex do not.
        source: where the mesh came from (path or a label).
        warnings: messages about problems the run survived.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    edges: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray
    edge_face_count: np.ndarray
    valid: np.ndarray
    source: str = ""
    warnings: tuple[str, ...] = field(default=())

    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 facet corner coordinates."""
        return self.vertices[self.faces]

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """(min (3,), max (3,)) of the vertices (welding keeps only vertices that facets use)."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    @property
    def diagonal(self) -> float:
        lo, hi = self.bbox
        return float(np.linalg.norm(hi - lo))

    @cached_property
    def centroids(self) -> np.ndarray:
        """(F, 3) facet barycentres."""
        return self.triangles.mean(axis=1)

    @property
    def volume(self) -> float:
        """Signed enclosed volume, mm³ (positive when normals point outward)."""
        t = self.triangles
        return float(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6.0)

    def transformed(self, rotation: np.ndarray, rest_on_bed: bool = True) -> "Mesh":
        """This mesh rotated by `rotation` (3, 3); with `rest_on_bed`, translated so min z = 0.

        Topology and facet order are unchanged.
        """
        rotation = np.asarray(rotation, dtype=np.float64)
        vertices = self.vertices @ rotation.T
        if rest_on_bed:
            vertices = vertices - np.array([0.0, 0.0, vertices[:, 2].min()])
        return Mesh(
            vertices=vertices,
            faces=self.faces,
            normals=self.normals @ rotation.T,
            areas=self.areas,
            edges=self.edges,
            face_edges=self.face_edges,
            edge_faces=self.edge_faces,
            edge_face_count=self.edge_face_count,
            valid=self.valid,
            source=self.source,
            warnings=self.warnings,
        )


def load_stl(path: str | os.PathLike) -> Mesh:
    """Read a binary or ASCII STL file into a welded `Mesh`.

    Raises UserError (one line, names the fix) for a missing or unreadable file, a file that is not an
    STL, zero facets, non-finite coordinates, or facets that are all degenerate.
    """
    from holeopt.fileio import read_input

    path = os.fspath(path)
    data = read_input(path, "an STL file")
    triangles, stored_normals = parse_stl_bytes(data, path)
    mesh = mesh_from_triangles(triangles, source=path, stored_normals=stored_normals)
    check_size(mesh)
    return mesh


def check_size(mesh: Mesh) -> None:
    """UserError for a part larger than MAX_PART_SIZE in some direction: an STL in other units than mm
    (or garbage coordinates), refused before any stage spends minutes and gigabytes on it."""
    lo, hi = mesh.bbox
    size = float((hi - lo).max())
    if size > MAX_PART_SIZE:
        raise UserError(f"{mesh.source or 'mesh'}: the part is {size:.3g} mm across, more than {MAX_PART_SIZE / 1000:g} m; "
                        "is the STL in other units than millimetres (micrometres, or scaled by mistake)? scale it to mm")


def parse_stl_bytes(data: bytes, label: str = "<stl>") -> tuple[np.ndarray, np.ndarray]:
    """Parse STL bytes. Returns (triangles (F, 3, 3) float64, stored normals (F, 3) float64).

    ASCII when the text (after an optional UTF-8 byte-order mark and blanks) starts with "solid" and
    holds no NUL byte; otherwise binary, whose facet count must match the file size exactly (a count
    that disagrees is an error saying which way: a truncated file or one with more data than facets).
    Files that are something else renamed (PNG, ZIP, UTF-16 text, ...) are named as such.
    """
    if len(data) == 0:
        raise UserError(f"{label}: file is empty; it is not an STL")
    for magic, what in _NOT_STL:
        if data.startswith(magic):
            raise UserError(f"{label}: not an STL file: it is {what}")
    text = data[3:] if data.startswith(b"\xef\xbb\xbf") else data
    sized = _binary_size_matches(data)
    if text.lstrip()[:5].lower() == b"solid" and b"\x00" not in data and not sized:
        triangles, normals = _parse_ascii(text, label)
    elif sized or b"\x00" in data:
        triangles, normals = _parse_binary(data, label)
    else:
        raise UserError(f"{label}: not an STL file (text that does not start with 'solid', and not a binary STL)")
    if len(triangles) == 0:
        raise UserError(f"{label}: the STL has zero facets; export the part again")
    if not np.isfinite(triangles).all():
        bad = int((~np.isfinite(triangles).all(axis=(1, 2))).sum())
        raise UserError(f"{label}: {bad} facets have NaN or infinite coordinates; repair or re-export the STL")
    return triangles, np.nan_to_num(normals)


def _binary_size_matches(data: bytes) -> bool:
    return len(data) >= 84 and 84 + _RECORD.itemsize * int.from_bytes(data[80:84], "little") == len(data)


def _parse_binary(data: bytes, label: str) -> tuple[np.ndarray, np.ndarray]:
    """Binary STL: 80-byte header, uint32 facet count, 50-byte records; the count must fit the size."""
    if len(data) < 84:
        raise UserError(f"{label}: not an STL file ({len(data)} bytes: too short for a binary STL, and not ASCII 'solid ...')")
    count = int.from_bytes(data[80:84], "little")
    expected = 84 + _RECORD.itemsize * count
    if expected != len(data):
        held = (len(data) - 84) / _RECORD.itemsize
        held_text = f"{held:.0f}" if held == int(held) else f"{held:.2f}"
        if len(data) < expected:
            raise UserError(f"{label}: binary STL header says {count} facets ({expected} bytes) but the file has "
                            f"{len(data)} bytes, {held_text} facets: it is truncated; export or download it again")
        raise UserError(f"{label}: binary STL header says {count} facets ({expected} bytes) but the file has "
                        f"{len(data)} bytes, {held_text} facets' worth: the count or the file is wrong; export it again")
    records = np.frombuffer(data, dtype=_RECORD, count=count, offset=84)
    return records["vertices"].astype(np.float64), records["normal"].astype(np.float64)


def _parse_ascii(data: bytes, label: str) -> tuple[np.ndarray, np.ndarray]:
    """ASCII STL (`solid … facet normal nx ny nz outer loop vertex x y z ×3 endloop endfacet … endsolid`),
    tokenised and converted in numpy (importing numpy-stl alone takes longer than this)."""
    tokens = np.array(data.lower().split())
    vertex = np.flatnonzero(tokens == b"vertex")
    normal = np.flatnonzero(tokens == b"normal")
    facets = int(np.count_nonzero(tokens == b"facet"))
    if len(vertex) != 3 * facets or len(normal) != facets or int(np.count_nonzero(tokens == b"endfacet")) != facets:
        raise UserError(f"{label}: malformed ASCII STL ({facets} facets, {len(vertex)} vertices, {len(normal)} normals; "
                        "every facet needs one normal and three vertices); re-export the part")
    if facets and (vertex[-1] + 3 >= len(tokens) or normal[-1] + 3 >= len(tokens)):
        raise UserError(f"{label}: malformed ASCII STL (the file ends inside a facet); re-export the part")
    try:
        corners = tokens[vertex[:, None] + np.arange(1, 4)].astype(np.float64)
        normals = tokens[normal[:, None] + np.arange(1, 4)].astype(np.float64)
    except ValueError:
        raise UserError(f"{label}: malformed ASCII STL (a vertex or normal is not three numbers); re-export the part") from None
    last_facet = int(np.flatnonzero(tokens == b"endfacet")[-1]) if facets else 0
    if facets and not (tokens[last_facet + 1 :] == b"endsolid").any():
        raise UserError(f"{label}: malformed ASCII STL (no 'endsolid' after the last facet: the file is truncated); "
                        "export or download it again")
    # float32 like binary STL, numpy-stl, PrusaSlicer and Cura: the same part gives the same mesh either way
    return corners.astype(np.float32).astype(np.float64).reshape(-1, 3, 3), normals.reshape(-1, 3)


def mesh_from_triangles(
    triangles: np.ndarray, source: str = "", stored_normals: np.ndarray | None = None
) -> Mesh:
    """Weld (F, 3, 3) triangle corners into a `Mesh` and build its adjacency.

    Args:
        triangles: (F, 3, 3) corner coordinates, mm, in STL order.
        source: a label for messages.
        stored_normals: (F, 3) normals written in the STL (zero rows allowed), used only to count
            facets whose winding disagrees with their stored normal.
    """
    triangles = np.asarray(triangles, dtype=np.float64)
    if triangles.ndim != 3 or triangles.shape[1:] != (3, 3) or len(triangles) == 0:
        raise UserError(f"{source or 'mesh'}: the STL has zero facets; export the part again")
    if not np.isfinite(triangles).all():
        raise UserError(f"{source or 'mesh'}: facets have NaN or infinite coordinates; repair the STL")
    warnings: list[str] = []
    vertices, faces = weld(triangles)
    corners = vertices[faces]
    cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    lo, hi = triangles.reshape(-1, 3).min(axis=0), triangles.reshape(-1, 3).max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    repeated_vertex = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    valid = (double_area > 2 * DEGENERATE_RELATIVE_AREA * diag * diag) & ~repeated_vertex
    if not valid.any():
        raise UserError(f"{source or 'mesh'}: all {len(faces)} facets are degenerate (zero area); the STL holds no solid")
    if (~valid).any():
        warnings.append(f"{int((~valid).sum())} degenerate facets (zero area) ignored")
    duplicate = duplicate_facets(faces, ~repeated_vertex)
    if duplicate.any():
        warnings.append(f"{int(duplicate.sum())} duplicated facets (the same corners as an earlier facet) ignored")
        valid &= ~duplicate
    # corners only ignored facets use (a degenerate facet away from the part) would still count in the
    # bounding box and the bed placement: such facets are collapsed onto a vertex of the part
    used = np.zeros(len(vertices), dtype=bool)
    used[faces[valid]] = True
    stray = ~valid & ~used[faces].all(axis=1)
    if stray.any():
        faces = faces.copy()
        faces[stray] = faces[np.flatnonzero(valid)[0], 0]
        keep = np.zeros(len(vertices), dtype=bool)
        keep[faces] = True
        index = np.cumsum(keep) - 1
        vertices, faces = vertices[keep], index[faces]
        corners = vertices[faces]
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        double_area = np.linalg.norm(cross, axis=1)
        repeated_vertex |= stray
        used = np.zeros(len(vertices), dtype=bool)
        used[faces[valid]] = True
    flat_sheet(vertices[used], source)
    normals = np.zeros_like(cross)
    normals[valid] = cross[valid] / double_area[valid, None]
    areas = np.where(valid, double_area / 2.0, 0.0)

    if stored_normals is not None:
        stored = np.asarray(stored_normals, dtype=np.float64)
        given = np.linalg.norm(stored, axis=1) > 0.5
        disagree = int((given & valid & (np.einsum("ij,ij->i", stored, normals) < 0)).sum())
        if disagree:
            warnings.append(f"{disagree} facets whose stored normal disagrees with their winding (winding used)")

    takes_part = ~repeated_vertex & ~duplicate
    edges, face_edges, edge_faces, edge_face_count, inconsistent = build_adjacency(faces, takes_part)
    open_edges = int((edge_face_count == 1).sum())
    nonmanifold = int((edge_face_count > 2).sum())
    if open_edges:
        warnings.append(f"{open_edges} open boundary edges (the mesh has gaps)")
    if nonmanifold:
        warnings.append(f"{nonmanifold} non-manifold edges (shared by more than two facets)")
    if inconsistent:
        warnings.append(f"{inconsistent} edges between facets of opposite winding (flipped facets)")

    signed_volume = float(np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6.0)
    if signed_volume < 0 and open_edges == 0:
        warnings.append("the mesh is inside out (normals point inward); all facets flipped")
        faces = faces[:, [0, 2, 1]]
        normals = -normals
        edges, face_edges, edge_faces, edge_face_count, inconsistent = build_adjacency(faces, takes_part)

    return Mesh(
        vertices=vertices,
        faces=faces,
        normals=normals,
        areas=areas,
        edges=edges,
        face_edges=face_edges,
        edge_faces=edge_faces,
        edge_face_count=edge_face_count,
        valid=valid,
        source=source,
        warnings=tuple(warnings),
    )


def duplicate_facets(faces: np.ndarray, candidates: np.ndarray) -> np.ndarray:
    """(F,) bool: facets among `candidates` with the same three vertices (in any order or winding) as an
    earlier candidate. A duplicated facet doubles the surface (twice the facet area, non-manifold edges,
    every cut twice) and is ignored like a degenerate one."""
    index = np.flatnonzero(candidates)
    out = np.zeros(len(faces), dtype=bool)
    if len(index) < 2:
        return out
    corners = np.sort(faces[index], axis=1)
    if int(corners.max()) < 1 << 21:
        key = (corners[:, 0] << 42) | (corners[:, 1] << 21) | corners[:, 2]
        _, first = np.unique(key, return_index=True)
    else:
        _, first = np.unique(corners, axis=0, return_index=True)
    out[index] = True
    out[index[first]] = False
    return out


def flat_sheet(points: np.ndarray, source: str = "") -> None:
    """UserError when the (P, 3) corners of the facets lie in one plane (a single triangle, a sheet):
    such an STL encloses no volume and prints nothing."""
    if len(points) >= 4:
        centred = points - points.mean(axis=0)
        _, singular, vt = np.linalg.svd(centred.T @ centred)
        spread = np.abs(centred @ vt[-1]).max()
        size = float(np.ptp(points, axis=0).max())
        if spread > WELD_RELATIVE_TOLERANCE * size:
            return
    raise UserError(f"{source or 'mesh'}: every facet lies in one plane (a single triangle or a flat sheet): the STL "
                    "encloses no volume; export the solid part")


def weld(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident corners. Returns (vertices (V, 3), faces (F, 3) int64).

    Corners closer than WELD_RELATIVE_TOLERANCE × bbox diagonal on a grid are merged; the welded
    vertex is the first corner seen, so the result is deterministic.
    """
    corners = triangles.reshape(-1, 3)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    tolerance = max(float(np.linalg.norm(hi - lo)) * WELD_RELATIVE_TOLERANCE, 1e-12)
    keys = np.floor((corners - lo) / tolerance + 0.5).astype(np.int64)
    # one int64 per grid cell (21 bits an axis: the grid has at most 1/WELD_RELATIVE_TOLERANCE cells)
    packed = (keys[:, 0] << 42) | (keys[:, 1] << 21) | keys[:, 2]
    _, first, inverse = np.unique(packed, return_index=True, return_inverse=True)
    vertices = corners[first]
    return vertices, inverse.reshape(-1, 3).astype(np.int64)


def build_adjacency(faces: np.ndarray, valid: np.ndarray):
    """Edge tables of a triangle mesh; `valid` (F,) bool marks the facets that take part.

    Returns:
        edges (E, 2) sorted vertex pairs; face_edges (F, 3) (-1 on facets not taking part); edge_faces (E, 2)
        first two facets per edge (-1 absent); edge_face_count (E,); count of manifold edges whose
        two facets traverse the edge in the same direction (inconsistent winding).
    """
    n_faces = len(faces)
    directed = np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1)  # (F, 3, 2)
    face_ids = np.repeat(np.arange(n_faces), 3)
    directed = directed.reshape(-1, 2)
    keep = np.repeat(valid, 3)
    undirected = np.sort(directed, axis=1)[keep]
    n_vertices = int(faces.max()) + 1
    packed, inverse = np.unique(undirected[:, 0] * n_vertices + undirected[:, 1], return_inverse=True)
    edges = np.stack([packed // n_vertices, packed % n_vertices], axis=1)
    inverse = inverse.reshape(-1)
    face_edges = np.full(n_faces * 3, -1, dtype=np.int64)
    face_edges[keep] = inverse
    face_edges = face_edges.reshape(n_faces, 3)

    n_edges = len(edges)
    edge_face_count = np.bincount(inverse, minlength=n_edges).astype(np.int64)
    order = np.argsort(inverse, kind="stable")
    sorted_edge = inverse[order]
    sorted_face = face_ids[keep][order]
    sorted_forward = (directed[keep][:, 0] < directed[keep][:, 1])[order]
    starts = np.searchsorted(sorted_edge, np.arange(n_edges))
    edge_faces = np.full((n_edges, 2), -1, dtype=np.int64)
    edge_faces[:, 0] = sorted_face[starts]
    has_second = edge_face_count >= 2
    edge_faces[has_second, 1] = sorted_face[starts[has_second] + 1]
    manifold = edge_face_count == 2
    same_direction = sorted_forward[starts[manifold]] == sorted_forward[starts[manifold] + 1]
    return edges, face_edges, edge_faces, edge_face_count, int(same_direction.sum())


def save_stl(path: str | os.PathLike, triangles: np.ndarray, header: str = "stl2gcode") -> None:
    """Write (F, 3, 3) triangles as a binary STL, via a temp file renamed into place."""
    triangles = np.asarray(triangles, dtype=np.float64)
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    norm = np.linalg.norm(cross, axis=1, keepdims=True)
    normals = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
    record = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attr", "<u2")])
    records = np.zeros(len(triangles), dtype=record)
    records["normal"] = normals
    records["vertices"] = triangles
    from holeopt.fileio import atomic_write_bytes

    head = header.encode("ascii", "replace")[:80].ljust(80, b" ")
    atomic_write_bytes(path, head + np.uint32(len(triangles)).tobytes() + records.tobytes())
