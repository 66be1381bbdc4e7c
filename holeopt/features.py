"""Feature lines of a triangle mesh by dihedral angles and normal tensor voting (paper section 2.1–2.2).

Steps, with the paper's equation numbers:
1. dihedral angle θe of every manifold edge (eq. 1);
2. explicit feature edges θe ≥ θt1 (eq. 2) and implicit candidates 0 < θe ≤ θt2 (eq. 3);
3. normal voting tensor per vertex (eqs. 4–6) and its eigenvalues (eq. 7): face, sharp-edge or
   corner vertex;
4. an implicit candidate is a feature edge when both ends are feature vertices (sharp edge or corner)
   and it has at least two adjacent feature edges; at one of its ends at least the edge must also run
   along the crease, the eigenvector e3 of the smallest eigenvalue (as in Kim et al. [29]) — without
   this, the wall edges of a through hole in a thin plate, whose both ends lie on the rims, would
   pass the rule;
5. feature edges chained into closed loops.

All steps are whole-mesh numpy passes; there is no loop over facets or vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holeopt.graph import connected_components
from holeopt.mesh import Mesh

FACE, SHARP_EDGE, CORNER = 0, 1, 2


@dataclass(frozen=True)
class FeatureParams:
    """Parameters of feature-line extraction.

    mu1, mu2: the paper's weights in eqs. 2 and 3, in (0, 1).
    sigma: edge length of the neighbourhood cube of tensor voting (eq. 6), mm; None = 2 × the mean
        edge length.
    edge_ratio: a vertex is a sharp edge when λ2/λ1 exceeds this (the paper: "λ1 and λ2 dominant").
    corner_ratio: a vertex is a corner when λ3/λ1 exceeds this ("all three about equal").
    crease_deg: an implicit edge at a sharp-edge vertex deviates from the crease direction e3 by at
        most this, degrees.
    flat_deg: dihedral angles below this count as 0 (coplanar facets; STL float32 noise), degrees.
    """

    mu1: float = 0.5
    mu2: float = 0.5
    sigma: float | None = None
    edge_ratio: float = 0.01
    crease_deg: float = 30.0
    corner_ratio: float = 0.1
    flat_deg: float = 0.05


@dataclass(frozen=True, eq=False)
class FeatureLines:
    """Result of feature-line extraction.

    Attributes:
        dihedral: (E,) degrees, per mesh edge; NaN where the edge is not shared by two valid facets.
        theta_t1, theta_t2: the thresholds of eqs. 2 and 3, degrees.
        explicit: (E,) bool, θe ≥ θt1.
        implicit: (E,) bool, implicit candidates accepted by tensor voting.
        vertex_class: (V,) int8, FACE / SHARP_EDGE / CORNER.
        eigenvalues: (V, 3) descending eigenvalues of the vertex voting tensors.
        loops: closed feature loops, each an (n,) int64 array of vertex indices in order.
    """

    dihedral: np.ndarray
    theta_t1: float
    theta_t2: float
    explicit: np.ndarray
    implicit: np.ndarray
    vertex_class: np.ndarray
    eigenvalues: np.ndarray
    loops: tuple[np.ndarray, ...]

    @property
    def feature(self) -> np.ndarray:
        """(E,) bool, all feature edges."""
        return self.explicit | self.implicit


def dihedral_angles(mesh: Mesh) -> np.ndarray:
    """Eq. 1: (E,) angle between the normals of the two facets of each edge, degrees; NaN elsewhere."""
    f0, f1 = mesh.edge_faces[:, 0], mesh.edge_faces[:, 1]
    ok = (mesh.edge_face_count == 2) & (f1 >= 0)
    ok[ok] &= mesh.valid[f0[ok]] & mesh.valid[f1[ok]]
    angles = np.full(len(mesh.edges), np.nan)
    cosine = np.einsum("ij,ij->i", mesh.normals[f0[ok]], mesh.normals[f1[ok]])
    angles[ok] = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    return angles


def thresholds(dihedral: np.ndarray, mu1: float, mu2: float) -> tuple[float, float]:
    """Eqs. 2 and 3: (θt1, θt2) in degrees from the dihedral angles of all edges."""
    angles = dihedral[np.isfinite(dihedral)]
    mean = float(angles.mean()) if len(angles) else 0.0
    std = float(angles.std()) if len(angles) else 0.0
    theta_t1 = mean + mu1 * std if mean < 20.0 else mean
    small = angles[(angles > 0.0) & (angles <= mu2 * mean)]
    theta_t2 = float(small.mean()) if len(small) else 0.0
    return theta_t1, theta_t2


def voting_tensors(mesh: Mesh, sigma: float) -> np.ndarray:
    """Eqs. 4–6: (V, 3, 3) normal voting tensor of each vertex from its one-ring facets.

    μ_f = area(f)/area(max of the ring) · exp(−‖c_f − P_v‖ / (σ/3)); ring facets whose barycentre
    lies outside the cube of edge length σ centred on the vertex do not vote.
    """
    n_vertices = len(mesh.vertices)
    faces = mesh.faces[mesh.valid]
    normals = mesh.normals[mesh.valid]
    areas = mesh.areas[mesh.valid]
    centroids = mesh.vertices[faces].mean(axis=1)
    vertex = faces.reshape(-1)
    facet = np.repeat(np.arange(len(faces)), 3)
    ring_max = np.zeros(n_vertices)
    np.maximum.at(ring_max, vertex, areas[facet])
    offset = centroids[facet] - mesh.vertices[vertex]
    inside = (np.abs(offset) <= sigma / 2.0).all(axis=1)
    weight = areas[facet] / ring_max[vertex] * np.exp(-np.linalg.norm(offset, axis=1) / (sigma / 3.0))
    weight = np.where(inside, weight, 0.0)
    n = normals[facet]
    tensors = np.empty((n_vertices, 3, 3))
    for i in range(3):  # nine bincounts: much faster than np.add.at on (k, 3, 3)
        for j in range(i, 3):
            tensors[:, i, j] = tensors[:, j, i] = np.bincount(vertex, weight * n[:, i] * n[:, j], minlength=n_vertices)
    return tensors


def classify_vertices(eigenvalues: np.ndarray, params: FeatureParams) -> np.ndarray:
    """(V,) FACE / SHARP_EDGE / CORNER from descending eigenvalues (V, 3) (paper fig. 2)."""
    lam1 = np.maximum(eigenvalues[:, 0], 1e-300)
    classes = np.full(len(eigenvalues), FACE, dtype=np.int8)
    classes[eigenvalues[:, 1] / lam1 > params.edge_ratio] = SHARP_EDGE
    classes[eigenvalues[:, 2] / lam1 > params.corner_ratio] = CORNER
    return classes


def extract_feature_lines(mesh: Mesh, params: FeatureParams = FeatureParams()) -> FeatureLines:
    """Feature edges and closed feature loops of `mesh` (paper section 2)."""
    dihedral = dihedral_angles(mesh)
    dihedral = np.where(dihedral < params.flat_deg, 0.0, dihedral)
    theta_t1, theta_t2 = thresholds(dihedral, params.mu1, params.mu2)
    finite = np.isfinite(dihedral)
    explicit = finite & (dihedral >= theta_t1)
    candidate = finite & (dihedral > 0.0) & (dihedral <= theta_t2) & ~explicit

    edge_lengths = np.linalg.norm(mesh.vertices[mesh.edges[:, 0]] - mesh.vertices[mesh.edges[:, 1]], axis=1)
    sigma = params.sigma if params.sigma is not None else 2.0 * float(edge_lengths.mean())
    eigenvalues, eigenvectors = np.linalg.eigh(voting_tensors(mesh, sigma))
    eigenvalues = eigenvalues[:, ::-1]
    crease = eigenvectors[:, :, 0]  # e3: along a sharp edge
    vertex_class = classify_vertices(eigenvalues, params)
    is_feature_vertex = vertex_class != FACE

    a, b = mesh.edges[:, 0], mesh.edges[:, 1]
    direction = mesh.vertices[b] - mesh.vertices[a]
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-300)
    cos_crease = np.cos(np.radians(params.crease_deg))

    def along_crease(v):
        return (vertex_class[v] == CORNER) | (np.abs(np.einsum("ij,ij->i", direction, crease[v])) >= cos_crease)

    # one end suffices: where an implicit line meets another feature line, the crease there is the other's
    candidate &= is_feature_vertex[a] & is_feature_vertex[b] & (along_crease(a) | along_crease(b))
    # adjacent feature edges: those sharing an end vertex, explicit or surviving candidates
    marked = explicit | candidate
    per_vertex = np.bincount(mesh.edges[marked].reshape(-1), minlength=len(mesh.vertices))
    adjacent = per_vertex[mesh.edges[:, 0]] + per_vertex[mesh.edges[:, 1]] - 2 * marked
    implicit = candidate & (adjacent >= 2)

    loops = closed_loops(mesh.edges[explicit | implicit], len(mesh.vertices))
    return FeatureLines(
        dihedral=dihedral,
        theta_t1=theta_t1,
        theta_t2=theta_t2,
        explicit=explicit,
        implicit=implicit,
        vertex_class=vertex_class,
        eigenvalues=eigenvalues,
        loops=loops,
    )


def closed_loops(edges: np.ndarray, n_vertices: int) -> tuple[np.ndarray, ...]:
    """Chain feature edges (k, 2) into closed loops.

    A loop is a connected set of feature edges in which every vertex has exactly two feature edges.
    Returns each loop's vertices in order, starting at its lowest index, deterministic.
    """
    if len(edges) == 0:
        return ()
    degree = np.bincount(edges.reshape(-1), minlength=n_vertices)
    _, labels = connected_components(n_vertices, edges[:, 0], edges[:, 1])
    edge_label = labels[edges[:, 0]]
    bad_component = np.zeros(labels.max() + 1, dtype=bool)
    bad_component[labels[degree > 2]] = True
    bad_component[labels[degree == 1]] = True
    keep = ~bad_component[edge_label]
    edges, edge_label = edges[keep], edge_label[keep]
    if len(edges) == 0:
        return ()
    # neighbour table: each loop vertex has exactly two neighbours
    src = np.concatenate([edges[:, 0], edges[:, 1]])
    dst = np.concatenate([edges[:, 1], edges[:, 0]])
    order = np.lexsort((dst, src))
    src, dst = src[order], dst[order]
    first_neighbour = np.full(n_vertices, -1, dtype=np.int64)
    second_neighbour = np.full(n_vertices, -1, dtype=np.int64)
    first_neighbour[src[::2]] = dst[::2]
    second_neighbour[src[1::2]] = dst[1::2]
    first_list, second_list = first_neighbour.tolist(), second_neighbour.tolist()
    starts = np.full(labels.max() + 1, n_vertices, dtype=np.int64)
    np.minimum.at(starts, edge_label, edges.min(axis=1))
    loops = []
    for start in np.sort(starts[starts < n_vertices]).tolist():
        path = [start]
        previous, current = start, first_list[start]
        while current != start:  # walk the cycle: the neighbour that is not where we came from
            path.append(current)
            a = first_list[current]
            previous, current = current, (second_list[current] if a == previous else a)
        loops.append(np.array(path, dtype=np.int64))
    loops.sort(key=lambda loop: int(loop[0]))
    return tuple(loops)
