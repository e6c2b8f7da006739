# A whole interpolated manipulation: contact patches at every frame.

std_msgs/Header header          # stamp: when the series was made; frame_id: the object frame
string series_id                # the name the series was prepared under (Interpolate.series_id)
MeshIdentity mesh               # the object mesh all vertex indices refer to
float64 frame_rate              # frames per second
float64[] keyframe_times        # seconds from the start, one per annotated keyframe, increasing
string[] labels                 # every patch label that appears in the series
ContactFrame[] frames           # frame i is at keyframe_times[0] + i / frame_rate seconds
