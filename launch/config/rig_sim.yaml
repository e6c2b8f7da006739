# The simulated contact-tracing rig (paper III.A): a thermochromic-painted object on a turntable on a
# table, seen by a tripod RealSense D415 about 35 cm away and tilted down. Read by
# ct_capture.sim_rig.SimRig.from_yaml (sim camera) and by the reconstruction tests.
#
# World frame: turntable axis = +z, table top at z = 0, object's lowest point on the turntable top.
# Units: metres, seconds; angles in degrees only where the key says *_deg; colours RGB 0-255.

camera:
  # D415 colour stream at 1280x720 (factory-like values; depth is rendered aligned to colour).
  width: 1280
  height: 720
  fx: 915.0
  fy: 915.0
  cx: 640.0
  cy: 360.0
  distortion_model: none
  distance: 0.35          # camera centre to the look-at point on the turntable axis, m
  tilt_deg: 30.0          # optical axis below horizontal
  azimuth_deg: -90.0      # camera direction seen from the axis (about +z from +x): -90 = on the -y side
  target_height: 0.07     # look-at point on the axis above the table top, m
  fps: 30.0               # frame index -> time (fade, lighting) when no time is given

table:
  size: [1.0, 0.8, 0.03]  # x, y, thickness; top at z = 0, centred under the axis
  color: [156, 128, 98]

turntable:
  radius: 0.075
  height: 0.02
  color: [226, 226, 222]

wall:                     # backdrop behind the rig so the upper image rows have depth; null = none
  distance: 0.40          # from the axis, on the far side from the camera (table edge), m
  size: [1.6, 0.9]        # width, height above the table top
  color: [196, 198, 200]

background_color: [48, 48, 52]   # where rays hit nothing (no depth there)

object:
  mesh: box               # ct_mesh object name (box, lemon, flashlight, sphere, ...) or a mesh file path
  rotation_deg: [0.0, 0.0, 20.0]   # placement rotation, extrinsic x-y-z Euler angles, degrees
  keyframe: null          # keyframe file (.npz/.ply) whose labels are the contact patches; null = synthetic
  synthetic_patches:      # used when keyframe is null: discs of paint around random surface points
    count: 3
    radius: 0.012         # m
    seed: 0
  black: [20, 20, 22]     # thermochromic paint, cold
  pink: [236, 92, 158]    # thermochromic paint, warm (contact patch)
  color_fade: 0.01        # the pink signature decays as exp(-color_fade * t), 1/s (t from the first frame)

light:
  direction: [0.35, -0.55, 0.76]   # towards the light, world frame
  ambient: 0.35
  variation: 0.06         # relative amplitude of slow brightness drift (sinusoid)
  variation_period: 7.0   # s
  flicker: 0.015          # relative per-frame brightness jitter (std dev)

noise:
  seed: 0                 # frames are reproducible from (seed, frame index)
  color_sigma: 2.0        # colour sensor noise, std dev in 0-255 levels
  depth_sigma_ref: 0.0015 # depth noise std dev at ref_distance, m (D415 High Accuracy at close range)
  ref_distance: 0.35      # m; the std dev grows with z^2 (stereo disparity error)
  min_depth: 0.11         # closer than this: no depth, m
  max_depth: 3.0          # farther than this: no depth, m
  edge_jump: 0.01         # neighbouring depths differing more than this are a depth edge, m
  edge_band: 2            # pixels (at camera.width) either side of a depth edge that may drop out
  edge_dropout: 0.6       # probability that an edge-band pixel has no depth
  grazing_deg: 75.0       # surfaces seen more obliquely than this may drop out
  grazing_dropout: 0.7    # probability at 90 deg (linear from grazing_deg)
  random_dropout: 0.002   # probability that any pixel has no depth
  baseline: 0.055         # m, D415 stereo baseline: the right imager's occlusion shadow has no depth; 0 = off
