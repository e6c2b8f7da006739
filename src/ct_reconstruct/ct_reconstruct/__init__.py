"""From a scan bag to a vertex-coloured CAD mesh and automatically labelled contact patches."""
