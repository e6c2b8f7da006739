"""Object meshes and annotated keyframes: loading, validation, identity, surface graphs and GL-free rendering shared by every stage."""
