"""Object meshes and annotated keyframes: loading, validation, identity, surface graphs and GL-free rendering
shared by every stage."""

from .graph import (
                    GraphError,
                    connected_components,
                    dijkstra_path,
                    flood_fill,
                    neighbours,
                    path_length,
                    shortest_vertex_path,
                    vertex_adjacency,
)
from .keyframe import (
                    NO_CONTACT,
                    Keyframe,
                    KeyframeError,
                    PatchEvent,
                    label_color,
                    label_colors,
                    load_keyframe,
                    load_keyframe_with_mesh,
                    save_keyframe,
)
from .mesh import (
                    MeshError,
                    ObjectMesh,
                    check_mesh,
                    load_mesh,
                    load_vertex_colors,
                    repair_mesh,
                    save_mesh,
                    validate_mesh,
)
from .objects import OBJECT_NAMES, example_mesh_path, make_object

# The render() function is not re-exported: it would hide the ct_mesh.render module.
from .render import PinholeCamera, RaycastResult, contact_sheet, look_at, raycast, shade

__all__ = [
    "GraphError", "Keyframe", "KeyframeError", "MeshError", "NO_CONTACT", "OBJECT_NAMES", "ObjectMesh", "PatchEvent",
    "PinholeCamera", "RaycastResult", "check_mesh", "connected_components", "contact_sheet",
    "dijkstra_path", "example_mesh_path", "flood_fill", "label_color", "label_colors", "load_keyframe",
    "load_keyframe_with_mesh", "load_mesh", "load_vertex_colors", "look_at", "make_object",
    "neighbours", "path_length", "raycast", "repair_mesh", "save_keyframe", "save_mesh",
    "shade", "shortest_vertex_path", "validate_mesh", "vertex_adjacency",
]
