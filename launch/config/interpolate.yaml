# Parameters of the interpolator node (ct_interpolate, executable interpolation_node).
# Loaded by launch/interpolate.launch.py; a launch argument overrides its value only when given.
interpolator:
  ros__parameters:
    frame_id: object            # TF frame of the object: header.frame_id of frames, series, markers
    default_frame_rate: 10.0    # frames per second when an Interpolate request says 0
    path_method: flip           # flip (edge-flip geodesics) | dijkstra | euclidean (baselines)
    autostart: true             # stream a series on contact_frames as soon as it is prepared
    loop: false                 # play the series once (false) or over and over (true)
    publish_rate_scale: 1.0     # 1.0 = real time; 2.0 = twice as fast
    publish_markers: true       # MarkerArray of each streamed frame on contact_markers (RViz)
    series_bag_dir: ""          # where each prepared series is recorded as an MCAP bag; "" = off
    max_series: 16              # prepared series kept for GetContactFrame
    # Startup series (optional): set mesh_path and keyframe_paths to prepare one at start.
    mesh_path: ""
    series_id: default
