"""Object meshes and annotated keyframes: loading, validation, identity, surface graphs and GL-free rendering shared by every stage."""

from .graph import (GraphError, connected_components, dijkstra_path, flood_fill, neighbours,
                    shortest_vertex_path, vertex_adjacency)
from .keyframe import Keyframe, KeyframeError, load_keyframe, save_keyframe
from .mesh import MeshError, ObjectMesh, check_mesh, load_mesh, repair_mesh, save_mesh, validate_mesh
from .objects import example_mesh_path, make_object

__all__ = [
    "GraphError", "Keyframe", "KeyframeError", "MeshError", "ObjectMesh", "check_mesh",
    "connected_components", "dijkstra_path", "example_mesh_path", "flood_fill", "load_keyframe",
    "load_mesh", "make_object", "neighbours", "repair_mesh", "save_keyframe", "save_mesh",
    "shortest_vertex_path", "validate_mesh", "vertex_adjacency",
]
