# One contact patch P on the object's surface at one instant (paper section III.B).
# Points are in the object frame (the enclosing ContactFrame's header.frame_id), in metres.

string label                          # hand part: palm, thumb, index, middle, ring, pinky, or a user name
bool root_only                        # true while a patch being created (deleted) is only its source (sink)
                                      #   root PR: no boundary, no interior, zero area
uint32[] vertex_indices               # mesh vertices of P, boundary included, ascending
geometry_msgs/Point[] boundary_points # patch boundary PB as an ordered closed cycle (last point joins the
                                      #   first; not repeated), counter-clockwise about the outward normal
uint32[] boundary_vertices            # the nearest mesh vertex of each boundary point (same length)
uint32 root_vertex                    # patch root PR: the mesh vertex the interior is filled from
geometry_msgs/Point root_point        # position of root_vertex
geometry_msgs/Point centroid          # area-weighted centroid of P, moved onto the surface; this is the
                                      #   contact target c_t,i of the paper's reward (section IV.H)
geometry_msgs/Vector3 normal          # unit outward surface normal at the centroid
float64 area                          # surface area of P, m^2
