"""Contact patch interpolation along edge-flip surface geodesics, with an Interpolate service and a ContactFrame stream."""
