# The scan rig: turntable (Dynamixel XM430), camera (RealSense D415) and scanner (Scan action + bag
# recorder). One section per node name; read by launch/scan.launch.py and by `ct-scan-rig`, which
# override only the values whose arguments are given (sim, port, camera backend and serial, output folder).
# Units: radians, seconds, rad/s, rad/s^2 (parameter descriptions: `ros2 param describe`).

turntable:
  ros__parameters:
    sim: false                    # true: an in-process XM430 emulator instead of the serial port
    port: /dev/ttyUSB0
    baud_rate: 57600
    servo_id: 1
    operating_mode: position      # one turn [0, 2 pi); extended_position for multi-turn
    profile_velocity: 3.0         # rad/s (XM430-W210 limit 7.9)
    profile_acceleration: 10.0    # rad/s^2
    position_tolerance: 0.01      # rad
    settle_time: 0.1              # s at rest within tolerance before a rotation is done
    rotate_timeout: 10.0          # s
    comm_retries: 3
    packet_timeout: 0.05          # s to wait for a status packet (USB adapters add latency)
    zero_offset: 0.0              # rad
    joint_state_rate: 30.0        # Hz

camera:
  ros__parameters:
    backend: realsense            # realsense | playback | sim
    serial_number: ""             # empty: the only connected D415
    width: 1280
    height: 720
    fps: 30
    visual_preset: high_accuracy  # close range, few outliers
    emitter_enabled: true
    publish_pointcloud: false
    frame_id: camera_color_optical_frame

scanner:
  ros__parameters:
    output_dir: ~/ct_scans        # each scan: a new <trial>_<keyframe>_<UTC time> bag folder
    view_count: 12                # equal turntable increments
    frames_per_view: 3            # colour + depth pairs per view
    settle_time: 0.1              # s after the turntable reports the motion done
    rotate_timeout: 10.0          # s
    start_angle: 0.0              # rad
    record_pointcloud: false      # also record /camera/depth/color/points
    capture_timeout: 5.0          # s without a new frame pair before the scan aborts
    angle_tolerance: 0.01         # rad from the target for a view to count as settled
    discard_pairs: 0              # pairs skipped after settling (cameras stamping at publish time)
    sync_tolerance: 0.005         # s between colour and depth stamps of a pair
    reliable: true                # RELIABLE subscriptions (no image lost in transport)
    compression_level: 1          # zstd level of the MCAP chunks
    adaptive_compression: true    # raw chunks while the recorder queue is deep, instead of drops
    queue_size_mb: 320            # recorder queue bound
