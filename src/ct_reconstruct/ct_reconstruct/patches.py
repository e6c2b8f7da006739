"""Contact patches from the vertex-coloured mesh, automatically (the paper's IV.C did it by hand).

1. Activation score per coloured vertex: pink chroma relative to brightness,
   score = (R - G) / (R + G + B + k). The thermochromic paint goes from black to pink; a
   brightness-relative score is unchanged by illumination (a scale on R, G, B) and by the fade
   over a scan (pink fading toward black keeps R - G large relative to R + G + B), while k keeps
   dark noise on the black paint near zero.
2. Threshold: Otsu's (area-weighted) on the scores of the coloured vertices, never below
   `min_threshold`; no vertex above it (or classes too close together) means no contact.
3. A majority filter over each vertex's 1-ring smooths the boundary noise.
4. Connected components on the mesh; components smaller than `min_patch_area` (m^2) are removed;
   non-activated components smaller than `max_hole_area` and enclosed by a single patch are filled.
5. Hand-part labels from a labels file (label -> point in the object frame or vertex index): each
   label names the patch nearest to its point; patches no label names are `patch_<n>`, n being the
   number shown in the numbered-patch image. A per-vertex override keyframe wins over all of this.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from ct_mesh.graph import connected_components, vertex_adjacency
from ct_mesh.keyframe import Keyframe, load_keyframe
from ct_mesh.mesh import ObjectMesh

from .segment import ReconstructionError

NO_CONTACT_LABEL = "none"  # in an override file: force these vertices to no contact


@dataclass
class PatchOptions:
    """Patch segmentation parameters; areas in m^2."""

    brightness_floor: float = 0.15      # k in the score: keeps dark noise from becoming chroma
    min_threshold: float = 0.06         # score threshold never below this
    min_separation: float = 0.06        # Otsu classes closer than this: there is no activated class
    smooth_iterations: int = 1          # 1-ring majority filter passes
    min_patch_area: float = 2.0e-5      # smaller activated islands are noise (20 mm^2)
    max_hole_area: float = 6.0e-5       # smaller non-activated components inside one patch are filled
    max_label_distance: float = 0.02    # a label point farther than this from every patch is an error (m)
    split_touching: bool = True         # split patches joined by a narrow neck (touching finger pads)
    neck_ratio: float = 0.5             # split where the neck's half-width < this x the smaller pad's radius
    min_pad_radius: float = 0.003       # pads thinner than this (m, inscribed radius) never split off


@dataclass
class LabelSpec:
    """One entry of a labels file: a label and where its patch is (object frame, metres)."""

    label: str
    point: np.ndarray | None = None
    vertex: int | None = None


@dataclass
class PatchSegmentation:
    """Activated vertices, their patches and the labels given to them."""

    score: np.ndarray                   # (V,) activation score (0 where not coloured)
    threshold: float
    activated: np.ndarray               # (V,) bool, after smoothing, island removal and hole filling
    components: list[np.ndarray]        # vertex indices per patch, numbered as in the patch image
    component_names: list[str]
    labels: np.ndarray                  # (V,) int32, -1 no contact, else index into names
    names: list[str]
    notes: list[str] = field(default_factory=list)

    @property
    def activated_fraction(self) -> float:
        """Fraction of vertices in a patch."""
        return float((self.labels >= 0).mean())

    def keyframe(self, mesh: ObjectMesh, time: float) -> Keyframe:
        """The annotated keyframe (the format ct_interpolate reads); `time` in seconds."""
        return Keyframe(labels=self.labels.astype(np.int32), names=list(self.names), time=float(time),
                        mesh_hash=mesh.content_hash)


def label_confidence(score: np.ndarray, threshold: float, view_counts: np.ndarray) -> np.ndarray:
    """(V,) 0..1 per-vertex confidence of its label: score margin from the threshold x views (2+ = full).

    A vertex whose score is at the threshold could go either way (0); one at twice the threshold or
    at zero is sure (1). Seen by one view it counts half, unseen not at all.
    """
    margin = np.clip(np.abs(score - threshold) / max(threshold, 1e-9), 0.0, 1.0)
    return (margin * np.clip(view_counts / 2.0, 0.0, 1.0)).astype(np.float32)


def activation_score(colors: np.ndarray, brightness_floor: float = 0.15) -> np.ndarray:
    """Pink score (R - G) / (R + G + B + k) of RGB colours in 0..1."""
    c = np.asarray(colors, dtype=np.float64)
    return (c[:, 0] - c[:, 1]) / (c.sum(axis=1) + brightness_floor)


def otsu_threshold(values: np.ndarray, weights: np.ndarray | None = None,
                   bins: int = 256) -> tuple[float, float, float]:
    """Otsu's threshold of weighted values; returns (threshold, low class mean, high class mean)."""
    w = np.ones_like(values) if weights is None else weights
    hist, edges = np.histogram(values, bins=bins, weights=w)
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mt = m0[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        mu0 = m0 / w0
        mu1 = (mt - m0) / w1
        between = w0 * w1 * (mu0 - mu1) ** 2
    between[~np.isfinite(between)] = -1
    # the maximum is a plateau across an empty gap between well separated classes: take its middle
    top = np.flatnonzero(between >= between.max() * (1 - 1e-6))
    k = int(top[len(top) // 2])
    return float(edges[k + 1]), float(mu0[k]), float(mu1[k]) if np.isfinite(mu1[k]) else float(mu0[k])


def _majority(mesh: ObjectMesh, mask: np.ndarray, eligible: np.ndarray) -> np.ndarray:
    A = vertex_adjacency(mesh)
    A = (A != 0).astype(np.float64)
    votes = A @ mask.astype(np.float64) + mask
    total = A @ eligible.astype(np.float64) + eligible
    out = votes * 2 > total
    return out & eligible


def classify(mesh: ObjectMesh, colors: np.ndarray, colored: np.ndarray,
             opts: PatchOptions) -> tuple[np.ndarray, np.ndarray, float, list[str]]:
    """Activated vertices (before patch clean-up), score, threshold and notes."""
    score = np.zeros(len(mesh.vertices))
    score[colored] = activation_score(colors[colored], opts.brightness_floor)
    if colored.sum() < 10:
        raise ReconstructionError("no activated vertices: fewer than 10 vertices received colour")
    thr, lo, hi = otsu_threshold(score[colored], mesh.vertex_areas[colored])
    notes = [f"Otsu threshold {thr:.3f} (class means {lo:.3f} / {hi:.3f})"]
    if hi - lo < opts.min_separation:
        thr = max(opts.min_threshold, hi)  # one class only: nothing stands out
        notes.append(f"activation classes {hi - lo:.3f} apart (< {opts.min_separation}): no separate pink class")
    if thr < opts.min_threshold:
        notes.append(f"threshold raised to the floor {opts.min_threshold}")
        thr = opts.min_threshold
    act = colored & (score > thr)
    for _ in range(opts.smooth_iterations):
        act = _majority(mesh, act, colored)
    return act, score, thr, notes


def clean_patches(mesh: ObjectMesh, activated: np.ndarray,
                  opts: PatchOptions) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
    """Remove small islands and fill small enclosed holes; returns mask, components (by area), notes."""
    notes = []
    areas = mesh.vertex_areas
    comps = connected_components(mesh, activated)
    keep = np.zeros(len(activated), dtype=bool)
    dropped = 0
    for c in comps:
        if areas[c].sum() >= opts.min_patch_area:
            keep[c] = True
        else:
            dropped += 1
    if dropped:
        notes.append(f"removed {dropped} islands smaller than {opts.min_patch_area * 1e6:.0f} mm^2")
    comps = connected_components(mesh, keep)
    comp_of = np.full(len(keep), -1)
    for i, c in enumerate(comps):
        comp_of[c] = i
    A = vertex_adjacency(mesh)
    filled = 0
    holes = connected_components(mesh, ~keep)
    for h in holes:
        if areas[h].sum() >= opts.max_hole_area:
            continue
        ring = np.unique(A[h].indices)
        ring = ring[keep[ring]]
        owners = np.unique(comp_of[ring])
        if len(owners) == 1 and len(ring):
            keep[h] = True
            filled += 1
    if filled:
        notes.append(f"filled {filled} holes smaller than {opts.max_hole_area * 1e6:.0f} mm^2")
    comps = [np.sort(np.asarray(c, dtype=np.int64)) for c in connected_components(mesh, keep)]
    if opts.split_touching:
        pieces = []
        for c in comps:
            parts = split_touching(mesh, c, opts)
            if len(parts) > 1:
                notes.append(f"split a patch of {areas[c].sum() * 1e6:.0f} mm^2 at {len(parts) - 1} narrow neck(s)")
            pieces += parts
        comps = pieces
    comps.sort(key=lambda c: -areas[c].sum())
    return keep, comps, notes


def _subgraph(mesh: ObjectMesh, comp: np.ndarray):
    A = vertex_adjacency(mesh)
    return A[comp][:, comp]


def inscribed_radius(mesh: ObjectMesh, comp: np.ndarray) -> np.ndarray:
    """Per vertex of a patch: surface (edge-graph) distance to the nearest vertex outside it, metres."""
    from scipy.sparse.csgraph import dijkstra

    A = vertex_adjacency(mesh)
    inside = np.zeros(len(mesh.vertices), dtype=bool)
    inside[comp] = True
    sub = A[comp][:, comp]
    # distance from each boundary vertex to the outside: its shortest edge leaving the patch
    rows = A[comp]
    out_len = np.full(len(comp), np.inf)
    for k in range(len(comp)):
        lo, hi = rows.indptr[k], rows.indptr[k + 1]
        nb, w = rows.indices[lo:hi], rows.data[lo:hi]
        leave = w[~inside[nb]]
        if len(leave):
            out_len[k] = 0.5 * leave.min()  # the patch edge lies about halfway along the edge
    src = np.flatnonzero(np.isfinite(out_len))
    if len(src) == 0:
        return np.full(len(comp), np.inf)
    # one virtual source joined to every boundary vertex by its outside distance
    import scipy.sparse as sp
    n = len(comp)
    ext = sp.bmat([[sub, sp.csr_matrix((n, 1))],
                   [sp.csr_matrix((out_len[src], (np.zeros(len(src), int), src)), shape=(1, n)), None]]).tocsr()
    ext = ext.maximum(ext.T)
    return dijkstra(ext, indices=n, directed=False)[:n]


def split_touching(mesh: ObjectMesh, comp: np.ndarray, opts: PatchOptions) -> list[np.ndarray]:
    """Split a patch where pads touch through a narrow neck (watershed on the inscribed radius)."""
    if len(comp) < 8:
        return [comp]
    d = inscribed_radius(mesh, comp)
    sub = _subgraph(mesh, comp)
    parent = np.arange(len(comp))
    peak = np.full(len(comp), -1.0)
    basin = np.full(len(comp), -1)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    # graph distances are quantised by the edges: on coarse meshes demand deeper necks and bigger pads
    edge = mesh.mean_edge_length
    min_radius = max(opts.min_pad_radius, 1.5 * edge)
    for v in np.argsort(-d, kind="stable"):
        nb = sub.indices[sub.indptr[v]:sub.indptr[v + 1]]
        roots = {find(basin[u]) for u in nb if basin[u] >= 0}
        if not roots:
            basin[v] = v
            peak[v] = d[v]
            continue
        order = sorted(roots, key=lambda r: -peak[r])
        top = order[0]
        basin[v] = top
        for r in order[1:]:
            smaller = min(peak[top], peak[r])
            if smaller < min_radius or d[v] > opts.neck_ratio * smaller or smaller - d[v] < 1.5 * edge:
                parent[r] = top  # a shallow bump or a wide join: the same pad
                peak[top] = max(peak[top], peak[r])
    lab = np.array([find(b) for b in basin])
    pieces = [np.sort(comp[lab == r]) for r in np.unique(lab)]
    return pieces if len(pieces) > 1 else [comp]


def split_by_seeds(mesh: ObjectMesh, comp: np.ndarray, seeds: list[int]) -> list[np.ndarray]:
    """Split a patch among seed vertices: each vertex goes to the seed nearest along the surface."""
    from scipy.sparse.csgraph import dijkstra

    sub = _subgraph(mesh, comp)
    local = [int(np.searchsorted(comp, s)) for s in seeds]
    dist = dijkstra(sub, indices=local, directed=False)
    owner = np.argmin(dist, axis=0)
    return [np.sort(comp[owner == k]) for k in range(len(seeds))]


def read_yaml(path: Path, what: str) -> object:
    """A YAML file's data; errors name the file and at most the line and column, never its text."""
    try:
        return yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ReconstructionError(f"{what} {path} does not exist") from None
    except UnicodeDecodeError:
        raise ReconstructionError(f"{what} {path} is not a text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise ReconstructionError(f"{what} {path} is not valid YAML{where}") from None
    except OSError as exc:
        raise ReconstructionError(f"{what} {path}: cannot read it ({exc.strerror})") from None


def load_labels(path: str | Path) -> list[LabelSpec]:
    """Read a labels file: YAML mapping label -> [x, y, z] (object frame, metres) or a vertex index.

    Either at the top level or under a `labels:` key; a value may also be {point: [x,y,z]} or {vertex: n}.
    """
    path = Path(path)
    data = read_yaml(path, "labels file")
    if isinstance(data, dict) and isinstance(data.get("labels"), dict):
        data = data["labels"]
    if not isinstance(data, dict) or not data:
        raise ReconstructionError(f"labels file {path}: expected a mapping label -> [x, y, z] or vertex index")
    specs = []
    for label, value in data.items():
        label = str(label)
        if isinstance(value, dict):
            value = value.get("point", value.get("vertex"))
        if isinstance(value, bool):
            value = None
        if isinstance(value, int):
            specs.append(LabelSpec(label, vertex=int(value)))
        elif isinstance(value, (list, tuple)) and len(value) == 3 and all(isinstance(x, (int, float)) for x in value):
            specs.append(LabelSpec(label, point=np.asarray(value, dtype=np.float64)))
        else:
            # Named by position, not quoted: the file may not be the caller's (ct_ros.paths).
            raise ReconstructionError(
                f"labels file {path}: entry {len(specs) + 1} needs a point [x, y, z] in metres or a vertex "
                f"index, got a {type(value).__name__}")
    return specs


def assign_labels(mesh: ObjectMesh, components: list[np.ndarray], specs: list[LabelSpec],
                  opts: PatchOptions) -> tuple[list[np.ndarray], list[str], list[str]]:
    """Name components: each label names the patch nearest its point, else patch_<n>.

    Two or more labels on one patch split it among them (each vertex to the label nearest along the
    surface). Returns the (possibly split) components, their names and notes.
    """
    names = [f"patch_{i}" for i in range(len(components))]
    if not specs or not components:
        return components, names, []
    comp_of = np.full(len(mesh.vertices), -1)
    for i, c in enumerate(components):
        comp_of[c] = i
    members = np.flatnonzero(comp_of >= 0)
    from scipy.spatial import cKDTree
    tree = cKDTree(mesh.vertices[members])
    claims: dict[int, list[tuple[str, int]]] = {}
    for s in specs:
        if s.vertex is not None:
            if not 0 <= s.vertex < len(mesh.vertices):
                raise ReconstructionError(
                    f"label {s.label!r}: vertex {s.vertex} is not a vertex of the mesh ({len(mesh.vertices)} vertices)")
            p = mesh.vertices[s.vertex]
        else:
            p = s.point
        dist, k = tree.query(p)
        if dist > opts.max_label_distance:
            raise ReconstructionError(
                f"label {s.label!r} at {np.round(p, 4).tolist()} is {dist * 1000:.0f} mm from the nearest patch "
                f"(more than {opts.max_label_distance * 1000:.0f} mm): no patch to name")
        v = int(members[k])
        claims.setdefault(int(comp_of[v]), []).append((s.label, v))
    notes = []
    out_comps: list[np.ndarray] = []
    out_names: list[str] = []
    for i, c in enumerate(components):
        cl = claims.get(i, [])
        if len(cl) == 0:
            out_comps.append(c)
            out_names.append(names[i])
        elif len(cl) == 1:
            out_comps.append(c)
            out_names.append(cl[0][0])
        else:
            seeds = [v for _, v in cl]
            if len(set(seeds)) < len(seeds):
                raise ReconstructionError(
                    f"labels {', '.join(repr(name) for name, _ in cl)} point at the same vertex of patch {i}")
            for (label, _), piece in zip(cl, split_by_seeds(mesh, c, seeds)):
                out_comps.append(piece)
                out_names.append(label)
            notes.append(f"patch {i} split among the labels {', '.join(name for name, _ in cl)}")
    return out_comps, out_names, notes


def apply_override(labels: np.ndarray, names: list[str], path: str | Path,
                   vertex_count: int) -> tuple[np.ndarray, list[str]]:
    """Per-vertex override from a keyframe file (npz/ply): its labelled vertices take its labels."""
    try:
        kf = load_keyframe(path)
    except FileNotFoundError:
        raise ReconstructionError(f"override file {path} does not exist") from None
    except ValueError as exc:
        raise ReconstructionError(f"override file {path}: {exc}") from None
    if len(kf.labels) != vertex_count:
        raise ReconstructionError(
            f"override file {path} labels {len(kf.labels)} vertices, the mesh has {vertex_count}")
    labels = labels.copy()
    names = list(names)
    for i, name in enumerate(kf.names):
        sel = kf.labels == i
        if not sel.any():
            continue
        if name == NO_CONTACT_LABEL:
            labels[sel] = -1
            continue
        if name not in names:
            names.append(name)
        labels[sel] = names.index(name)
    # drop names nobody carries any more, keeping the order
    used = [i for i in range(len(names)) if (labels == i).any()]
    remap = np.full(len(names) + 1, -1)
    for new, old in enumerate(used):
        remap[old] = new
    labels = np.where(labels >= 0, remap[labels], -1).astype(np.int32)
    return labels, [names[i] for i in used]


def segment_patches(mesh: ObjectMesh, colors: np.ndarray, colored: np.ndarray,
                    labels_file: str | Path | None = None, override_file: str | Path | None = None,
                    opts: PatchOptions | None = None) -> PatchSegmentation:
    """Activated vertices -> cleaned patches -> named labels (see the module docstring)."""
    opts = opts or PatchOptions()
    specs = load_labels(labels_file) if labels_file else []
    act, score, thr, notes = classify(mesh, colors, colored, opts)
    keep, comps, more = clean_patches(mesh, act, opts)
    notes += more
    if not comps and override_file is None:
        raise ReconstructionError(
            f"no activated vertices: no pink patch of at least {opts.min_patch_area * 1e6:.0f} mm^2 on the "
            f"coloured mesh (score threshold {thr:.3f}); was the object touched and scanned soon enough?")
    comps, comp_names, more = assign_labels(mesh, comps, specs, opts)
    notes += more
    labels = np.full(len(mesh.vertices), -1, dtype=np.int32)
    for i, c in enumerate(comps):
        labels[c] = i
    names = list(comp_names)
    if override_file is not None:
        labels, names = apply_override(labels, names, override_file, len(mesh.vertices))
        notes.append(f"per-vertex override from {override_file}")
        if not names:
            raise ReconstructionError(f"no activated vertices left after the override {override_file}")
        for i, name in enumerate(names):  # a patch is one connected region (ct_interpolate needs that)
            parts = connected_components(mesh, labels == i)
            if len(parts) > 1:
                raise ReconstructionError(
                    f"override file {override_file}: label {name!r} covers {len(parts)} separate regions "
                    f"(sizes {', '.join(str(len(p)) for p in parts[:5])} vertices); a patch must be one region")
    return PatchSegmentation(score=score, threshold=thr, activated=labels >= 0, components=comps,
                             component_names=comp_names, labels=labels, names=names, notes=notes)
