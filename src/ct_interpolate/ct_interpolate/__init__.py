"""Contact patch interpolation along edge-flip surface geodesics, with an Interpolate service and a ContactFrame stream.

Each stage of the paper (sections III.B-C, IV.C-G) by its name, in the order the algorithm runs:

| paper | stage | function |
|---|---|---|
| III.B, IV.C | patch P of a keyframe (holes repaired by exterior flood fill) | `patches.extract_patch` |
| III.B | patch boundary PB | `patches.patch_boundary` |
| III.B | patch root PR | `patches.patch_root` |
| III.C | keyframe subdivision (keyframe k, k+1 -> interval k) | `core.subdivide_keyframes` |
| III.B, IV.D | interpolation boundary IB: point count | `interpolation_boundary.boundary_point_count` |
| III.B, IV.D | interpolation boundary IB: samples of PB | `interpolation_boundary.interpolation_boundary` |
| IV.D | correspondence IB_i -> IB_f | `interpolation_boundary.correspondence` |
| IV.E-F | geodesic paths, the B x T matrix M | `geodesics.PathTracer.geodesic_matrix` |
| III.C | a patch moving across an interval | `core.move_patch` |
| (beyond) | the default motion: boundary carried in the centre's geodesic polar coordinates | `carried.carry_patch` |
| III.C | creation (from a root-only source) / deletion (into a sink) | `core.create_patch` / `core.delete_patch` |
| IV.G | boundary BFS: PB(t) from IB(t) | `core.boundary_bfs` |
| IV.G | flood fill: P(t) from PB(t) and PR(t) | `core.flood_fill` |
| IV.G | P(t), PB(t) at a frame | `core.reconstruct_patch`, `core.Interpolation.frame` |

`core.interpolate(mesh, keyframes, options)` runs them all; generic mesh lookups (half-edges,
fewest-hop paths) are in `ct_mesh.topology`.
"""
