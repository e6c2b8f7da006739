# All contact patches on the object at one frame of a manipulation.

std_msgs/Header header                        # stamp: when published; frame_id: the object frame
string series_id                              # which prepared series this frame belongs to
uint32 frame_index                            # 0-based index in the series
builtin_interfaces/Duration time_from_start   # time since the start of the manipulation
string mesh_hash                              # MeshIdentity.content_hash of the mesh the indices refer to
ContactPatch[] patches                        # the patches present in this frame (any order)
