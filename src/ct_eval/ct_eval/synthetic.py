"""Synthetic manipulations with known truth at every frame, for measuring interpolation accuracy.

A scenario is a mesh plus, per hand part (label), a truth trajectory of a finger pad
(ct_mesh.pads: a geodesic disk or ellipse whose centre slides along a surface geodesic between
waypoints while its radii change linearly in time; pads may be created or deleted mid-way).
Keyframes are the truth sampled at chosen times, optionally with hand-annotation errors; every
other frame is ground truth for the interpolation in between. The scenario library below is the
accuracy benchmark's table; `precision_to_extension` is the product's example trial
(ct_mesh.example_trial) as a scenario.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ct_mesh import example_trial as _example
from ct_mesh.graph import vertex_adjacency
from ct_mesh.mesh import ObjectMesh
from ct_mesh.objects import make_object

# The pad model lives in ct_mesh (the example trial needs it); scenarios and tests use it from here.
from ct_mesh.pads import (  # noqa: F401
    DEFAULT_FRAME_RATE,
    PadTrajectory,
    PadTruth,
    PadWaypoint,
    SurfaceFields,
    _pad_state,
    surface_fields,
    waypoint,
)

from .metrics import boundary_mask


# --------------------------------------------------------------------------------------------
# Scenario
# --------------------------------------------------------------------------------------------
@dataclass
class Scenario(PadTruth):
    """A synthetic manipulation: mesh, per-label truth trajectory, timing and keyframe times."""

    name: str
    mesh: ObjectMesh
    pads: list[PadTrajectory]
    duration: float  # seconds; frames run from 0 to duration inclusive
    keyframe_times: list[float]
    frame_rate: float = DEFAULT_FRAME_RATE
    description: str = ""
    # Annotation errors put into the keyframes (not the truth), like a hand annotation's (IV.C):
    # this fraction of each patch's interior vertices left unlabelled (holes), and this many
    # stray labelled vertices just outside each patch (spurs). Seeded: deterministic.
    hole_fraction: float = 0.0
    spurs_per_patch: int = 0
    seed: int = 0

    def __post_init__(self) -> None:
        self._check_pads(f"scenario {self.name!r}")

    def _annotate(self, labels: np.ndarray, t: float) -> np.ndarray:
        """Keyframe labels at time t with this scenario's seeded annotation errors (if any)."""
        if self.hole_fraction > 0 or self.spurs_per_patch > 0:
            rng = np.random.default_rng([self.seed, int(round(t * 1e6))])
            return annotation_errors(self.mesh, labels, rng, self.hole_fraction, self.spurs_per_patch)
        return labels


def annotation_errors(
    mesh: ObjectMesh, labels: np.ndarray, rng: np.random.Generator, hole_fraction: float,
    spurs_per_patch: int,
) -> np.ndarray:
    """Labels with hand-annotation errors: interior holes and stray vertices outside each patch.

    Holes are interior vertices (all neighbours in the patch), no two adjacent, so the ring of
    neighbours round each hole stays labelled; spurs are unlabelled vertices touching the patch.
    Every patch therefore stays one connected region, as extract_patches requires.
    """
    out = labels.copy()
    adjacency = vertex_adjacency(mesh)
    for i in np.unique(labels[labels >= 0]).tolist():
        mask = labels == i
        interior = np.flatnonzero(mask & ~boundary_mask(mesh, mask))
        n_holes = int(round(hole_fraction * len(interior)))
        taken = np.zeros(len(labels), dtype=bool)
        holes: list[int] = []
        for v in rng.permutation(interior).tolist():
            if len(holes) >= n_holes:
                break
            neighbours = adjacency.indices[adjacency.indptr[v]:adjacency.indptr[v + 1]]
            if not taken[neighbours].any():
                taken[v] = True
                holes.append(v)
        out[np.array(holes, dtype=np.int64)] = -1
        ring = np.flatnonzero((adjacency @ mask.astype(np.int32) > 0) & (labels == -1))
        n_spurs = min(spurs_per_patch, len(ring))
        if n_spurs:
            out[rng.choice(ring, size=n_spurs, replace=False)] = i
    return out


# --------------------------------------------------------------------------------------------
# Scenario library
# --------------------------------------------------------------------------------------------
#: Edge lengths (metres) of the scenario meshes: full (about the examples' 1.5 mm) and quick.
FULL_EDGE_LENGTH = 0.0015
QUICK_EDGE_LENGTH = 0.004

_MESHES: dict[tuple[str, float], ObjectMesh] = {}


def scenario_mesh(name: str, edge_length: float) -> ObjectMesh:
    """make_object(name, edge_length), cached per process."""
    key = (name, round(edge_length, 6))
    if key not in _MESHES:
        _MESHES[key] = make_object(name, edge_length=edge_length)
    return _MESHES[key]


#: Short: the scenario tables below use it on every line.
_wp = waypoint


def sliding_disks(mesh: ObjectMesh, name: str = "sliding_disks") -> Scenario:
    """Two constant-size disks (9 and 10 mm) each sliding 25 mm along a geodesic, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.2))
    b0 = f.vertex_at((-1.0, 0.2, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.025))
    b1 = f.trace(b0, (0.0, 0.025, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.009), _wp(3.0, a1, 0.009)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.010), _wp(3.0, b1, 0.010)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 3.0],
                    description="two disks sliding 25 mm, constant radius")


def growing_shrinking(mesh: ObjectMesh, name: str = "growing_shrinking") -> Scenario:
    """One disk growing 5 -> 11 mm while sliding 10 mm, one shrinking 11 -> 5 mm in place, 2 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.010))
    b0 = f.vertex_at((-1.0, 0.0, 0.1))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.005), _wp(2.0, a1, 0.011)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.011), _wp(2.0, b0, 0.005)]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="disk growing 5->11 mm while sliding; disk shrinking 11->5 mm")


def crossing_edge(mesh: ObjectMesh, name: str = "crossing_edge") -> Scenario:
    """Two 8 mm disks sliding over the box's sharp edges (a top edge and a vertical edge), 2 s."""
    f = surface_fields(mesh)
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    c = (lo + hi) / 2
    inset = 0.012
    a0 = f.nearest_vertex((hi[0], c[1], hi[2] - inset))
    a1 = f.nearest_vertex((hi[0] - inset, c[1], hi[2]))
    b0 = f.nearest_vertex((c[0] + 0.2 * (hi[0] - c[0]), hi[1], c[2]))
    b1 = f.nearest_vertex((hi[0], hi[1] - inset - 0.004, c[2]))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.008), _wp(2.0, b1, 0.008)]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="disks sliding across a top edge and a vertical edge of the box")


def ellipses(mesh: ObjectMesh, name: str = "ellipses") -> Scenario:
    """A 12 x 6 mm ellipse sliding 20 mm and turning 45 degrees; a 10 x 5 mm one sliding sideways."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.020, 0.0))
    b0 = f.vertex_at((-1.0, 0.0, 0.0))
    b1 = f.trace(b0, (0.0, 0.015, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.012, 0.006, (0, 0, 1)),
                                _wp(2.0, a1, 0.012, 0.006, (0, 1, 1))]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.010, 0.005, (0, 0, 1)),
                                _wp(2.0, b1, 0.010, 0.005, (0, 0, 1))]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="ellipses sliding, one turning 45 deg")


def deforming(mesh: ObjectMesh, name: str = "deforming") -> Scenario:
    """Patches deforming non-uniformly (issue 11): one axis stretches while the other shrinks, 2 s.

    A round 8 mm pad slides 15 mm while it becomes a 13 x 4 mm ellipse turned 45 degrees; a
    12 x 5 mm ellipse stays in place while it becomes a 6 x 10 mm one (its long axis shrinks and
    its short axis grows: a non-rigid change no rotation or scale describes).
    """
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.015, 0.0))
    b0 = f.vertex_at((-1.0, 0.0, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008, 0.008, (0, 0, 1)),
                                _wp(2.0, a1, 0.013, 0.004, (0, 1, 1))]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.012, 0.005, (0, 0, 1)),
                                _wp(2.0, b0, 0.006, 0.010, (0, 0, 1))]),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="non-uniform deformation: stretch one axis, shrink the other")


def created_patch(mesh: ObjectMesh, name: str = "created_patch") -> Scenario:
    """A finger sliding 20 mm while a 14 mm palm pad is created at 1.0 s and grows until 2 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.3))
    a1 = f.trace(a0, (0.0, 0.020, 0.0))
    p0 = f.vertex_at((-1.0, 0.0, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("palm", [_wp(2.0, p0, 0.014)], create_time=1.0),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="palm created mid-way from a root-only source (event 1.0 s)")


def deleted_patch(mesh: ObjectMesh, name: str = "deleted_patch") -> Scenario:
    """A finger sliding 20 mm while a 10 mm thumb pad collapses to a sink by 1.0 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.0, 0.020))
    t0 = f.vertex_at((-1.0, 0.0, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(2.0, a1, 0.008)]),
        PadTrajectory("thumb", [_wp(0.0, t0, 0.010)], delete_time=1.0),
    ]
    return Scenario(name, mesh, pads, 2.0, [0.0, 2.0],
                    description="thumb deleted mid-way into a root-only sink (event 1.0 s)")


def rolling(mesh: ObjectMesh, name: str = "rolling") -> Scenario:
    """Two-finger roll (paper V.B): opposite 9 mm pads each rolling 31 mm around the body, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, -0.3))
    b0 = f.vertex_at((-1.0, 0.0, -0.3))
    a1 = f.trace(a0, (0.0, 0.031, 0.0))
    b1 = f.trace(b0, (0.0, -0.031, 0.0))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.009), _wp(3.0, a1, 0.009)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.009), _wp(3.0, b1, 0.009)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 3.0],
                    description="two-finger roll: opposite pads rolling about 120 deg round the body")


def annotation_noise(mesh: ObjectMesh, name: str = "annotation_noise") -> Scenario:
    """sliding_disks with annotation errors in the keyframes: 10 % interior holes, 4 spurs each."""
    base = sliding_disks(mesh, name)
    base.hole_fraction, base.spurs_per_patch, base.seed = 0.10, 4, 7
    base.description = "sliding disks; keyframes with holes and stray vertices (truth is clean)"
    return base


def multi_keyframe(mesh: ObjectMesh, name: str = "multi_keyframe") -> Scenario:
    """Three keyframes: a disk on a bent path (8 -> 11 -> 7 mm), another sliding out and back, 3 s."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.0))
    a1 = f.trace(a0, (0.0, 0.018, 0.0))
    a2 = f.trace(a1, (0.0, 0.0, 0.018))
    b0 = f.vertex_at((-1.0, 0.0, 0.0))
    b1 = f.trace(b0, (0.0, 0.0, -0.015))
    pads = [
        PadTrajectory("index", [_wp(0.0, a0, 0.008), _wp(1.5, a1, 0.011), _wp(3.0, a2, 0.007)]),
        PadTrajectory("thumb", [_wp(0.0, b0, 0.009), _wp(1.5, b1, 0.009), _wp(3.0, b0, 0.009)]),
    ]
    return Scenario(name, mesh, pads, 3.0, [0.0, 1.5, 3.0],
                    description="3 keyframes: bent path with size change; out-and-back slide")


def fast_slide(mesh: ObjectMesh, name: str = "fast_slide") -> Scenario:
    """A 6 mm pad sliding 40 mm in 0.3 s (13 mm a frame at 10 fps: more than its diameter)."""
    f = surface_fields(mesh)
    a0 = f.vertex_at((1.0, 0.0, 0.1))
    a1 = f.trace(a0, (0.0, 0.040, 0.0))
    pads = [PadTrajectory("index", [_wp(0.0, a0, 0.006), _wp(0.3, a1, 0.006)])]
    return Scenario(name, mesh, pads, 0.3, [0.0, 0.3],
                    description="fast slide: 6 mm pad moving 13 mm per frame")


# --------------------------------------------------------------------------------------------
# Example trial (the paper's Fig. 5 case, ct_mesh.example_trial) and the speed reference trial
# --------------------------------------------------------------------------------------------
def example_trial(edge_length: float = FULL_EDGE_LENGTH) -> Scenario:
    """The example trial as a scenario: precision_to_extension on the example box (paper Fig. 5)."""
    return precision_to_extension(scenario_mesh(_example.OBJECT, edge_length), "example_trial/box")


def precision_to_extension(mesh: ObjectMesh, name: str = "precision_to_extension") -> Scenario:
    """Box, keyframes at 0, 1.5, 3.0 s: precision grasp -> parallel extension (paper Fig. 5)."""
    return Scenario(name, mesh, _example.precision_to_extension_pads(mesh), _example.DURATION,
                    list(_example.KEYFRAME_TIMES),
                    description="paper Fig. 5: precision grasp -> parallel extension over an edge")


#: (scenario builder, object) pairs of the accuracy benchmark, in table order.
SCENARIO_SPECS: list[tuple[Callable[[ObjectMesh, str], Scenario], str]] = [
    (sliding_disks, "sphere"),
    (sliding_disks, "lemon"),
    (sliding_disks, "flashlight"),
    (growing_shrinking, "ellipsoid"),
    (crossing_edge, "box"),
    (ellipses, "ellipsoid"),
    (ellipses, "cylinder"),
    (deforming, "ellipsoid"),
    (created_patch, "cylinder"),
    (deleted_patch, "sphere"),
    (multi_keyframe, "lemon"),
    (rolling, "flashlight"),
    (annotation_noise, "sphere"),
    (precision_to_extension, "box"),
]


def scenario_names() -> list[str]:
    """Names of the standard scenarios, `builder/object`."""
    return [f"{b.__name__}/{obj}" for b, obj in SCENARIO_SPECS]


def make_scenario(name: str, edge_length: float = FULL_EDGE_LENGTH) -> Scenario:
    """Build one standard scenario by name (`builder/object`, e.g. `crossing_edge/box`)."""
    for builder, obj in SCENARIO_SPECS:
        if f"{builder.__name__}/{obj}" == name:
            return builder(scenario_mesh(obj, edge_length), name)
    raise ValueError(f"unknown scenario {name!r}; known: {', '.join(scenario_names())}")


def standard_scenarios(quick: bool = False) -> list[Scenario]:
    """Every standard scenario, on coarse (quick) or example-resolution meshes."""
    edge = QUICK_EDGE_LENGTH if quick else FULL_EDGE_LENGTH
    return [make_scenario(n, edge) for n in scenario_names()]


def reference_trial(mesh: ObjectMesh, duration: float = 4.9) -> Scenario:
    """The speed reference: 5 pads (12 mm) sliding 15-25 mm, two keyframes, 50 frames at 10 fps."""
    f = surface_fields(mesh)
    starts = [(1.0, 0.0, 0.3), (1.0, 0.5, -0.3), (-1.0, 0.0, 0.3), (-1.0, -0.5, -0.3), (0.0, 1.0, 0.5)]
    moves = [(0, 0, 0.025), (0, 0.02, 0), (0, 0, -0.02), (0, -0.015, -0.015), (0.02, 0, 0)]
    labels = ["thumb", "index", "middle", "ring", "palm"]
    pads = []
    for label, s, m in zip(labels, starts, moves):
        v0 = f.vertex_at(s)
        pads.append(PadTrajectory(label, [_wp(0.0, v0, 0.012), _wp(duration, f.trace(v0, m), 0.012)]))
    return Scenario("reference_trial", mesh, pads, duration, [0.0, duration],
                    description="speed reference: 5 pads, 2 keyframes, 50 frames")
