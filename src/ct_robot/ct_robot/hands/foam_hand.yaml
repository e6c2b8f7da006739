# Foam hand (ct_robot/hands/foam_hand.xml): which fingertip site serves which contact patch label.
#
# model:       the MJCF, relative to this file (or "gymnasium_robotics:<path in that installed package>").
# fingertips:  patch label -> MuJoCo site the label's target is followed with. A series label not listed
#              here is refused (ct-robot-track names it) unless ignored (--ignore-label LABEL).
# tip_radius:  m, radius of the fingertip pad around the site: the pad touches the surface at the patch
#              centroid c when its site is at c + tip_radius * n (n: the outward normal at c).
# tip_radii:   optional label -> its own pad radius (m), overriding tip_radius for that label.
# object_pose: optional {position: [x, y, z] m, quaternion: [w, x, y, z]} of the object frame in the
#              world. Without it the object is placed where the series' targets lie closest to the
#              fingertip workspaces (ct_robot.reach.place_object, docs/robot.md).
# extra_sites: optional sites added to the model at load, {site: {body: NAME, pos: [x, y, z]}}.
name: foam
model: foam_hand.xml
fingertips:
  thumb: thumb_tip
  index: index_tip
  middle: middle_tip
  ring: ring_tip
  little: little_tip
  pinky: little_tip   # ContactPatch.msg's name for the little finger
  palm: palm_pad      # the palm cannot move: only a target that stays on it is reachable
tip_radius: 0.008
tip_radii:
  palm: 0.0       # palm_pad lies on the palm's face
