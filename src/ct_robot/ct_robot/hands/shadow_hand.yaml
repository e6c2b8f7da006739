# Shadow Dexterous Hand, loaded at run time from the installed gymnasium-robotics package (its
# HandReach scene: the hand on its mount, 24 joints, 20 position servos, wrist included) and never
# copied. Keys as in foam_hand.yaml.
name: shadow
model: gymnasium_robotics:envs/assets/hand/reach.xml
fingertips:
  thumb: robot0:S_thtip
  index: robot0:S_fftip
  middle: robot0:S_mftip
  ring: robot0:S_rftip
  little: robot0:S_lftip
  pinky: robot0:S_lftip   # ContactPatch.msg's name for the little finger
  palm: ct_palm           # added below: the centre of the palm's front face; moves with the wrist only
# The distal phalanx is a capsule of radius 7.05 mm around the fingertip site's axis; the thumb's is
# 9.18 mm.
tip_radius: 0.00705
tip_radii:
  thumb: 0.00918
  palm: 0.0       # ct_palm lies on the palm's face
extra_sites:
  ct_palm: {body: "robot0:palm", pos: [0.011, -0.0111, 0.038]}
