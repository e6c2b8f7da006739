<!-- Tendon-driven foam hand after the paper's foam robot hands (section III.H): five fingers of three
     compliant hinge joints (springs pull each finger straight), each finger driven by one pair of
     antagonistic tendons (a flexor on the palmar side, an extensor on the back): 2N = 10 tendons.
     Each tendon is a fixed tendon (length linear in its finger's joint angles, moment arms in m) with
     a tension-only servo: command zeta in [-1, 1] is the target contraction zeta * 35 mm; the tendon
     pulls (up to 10 N) while it is longer than that, it never pushes. Frame: the palm faces -y, the
     fingers point +z and flex toward -y. Units: m, kg, s. hands/foam_hand.yaml maps labels to the
     fingertip sites. -->
<mujoco model="ct_foam_hand">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <joint type="hinge" axis="1 0 0" range="0 1.6" stiffness="0.05" springref="0" damping="0.004" armature="0.0001"/>
    <geom type="capsule" density="250" rgba="0.95 0.85 0.55 1" friction="1.0 0.01 0.001" condim="3"/>
    <site size="0.003" rgba="0.1 0.1 0.1 1"/>
    <general ctrlrange="-1 1" ctrllimited="true" forcelimited="true" forcerange="-10 0" dyntype="none"
             gaintype="fixed" biastype="affine" gainprm="-700" biasprm="0 -20000 -20"/>
  </default>
  <worldbody>
    <light pos="0 -0.6 0.6" dir="0 1 -1" diffuse="0.8 0.8 0.8"/>
    <body name="palm" pos="0 0 0">
      <geom name="palm" type="box" size="0.05 0.012 0.05" density="150"/>
      <site name="palm_pad" pos="0 -0.012 0.01"/>
      <body name="thumb_base" pos="-0.04 -0.012 -0.01" euler="0.0000 0.8727 0.0000">
        <body name="thumb_proximal">
          <joint name="thumb_j0"/>
          <geom name="thumb_proximal" fromto="0 0 0 0 0 0.04" size="0.008"/>
          <body name="thumb_middle" pos="0 0 0.04">
            <joint name="thumb_j1"/>
            <geom name="thumb_middle" fromto="0 0 0 0 0 0.032" size="0.008"/>
            <body name="thumb_distal" pos="0 0 0.032">
              <joint name="thumb_j2"/>
              <geom name="thumb_distal" fromto="0 0 0 0 0 0.018" size="0.008"/>
              <geom name="thumb_tip" type="sphere" pos="0 0 0.018" size="0.008" rgba="0.9 0.6 0.4 1"/>
              <site name="thumb_tip" pos="0 0 0.018"/>
            </body>
          </body>
        </body>
      </body>
      <body name="index_base" pos="-0.03 0.0 0.05" euler="0.0000 0.1396 0.0000">
        <body name="index_proximal">
          <joint name="index_j0"/>
          <geom name="index_proximal" fromto="0 0 0 0 0 0.045" size="0.008"/>
          <body name="index_middle" pos="0 0 0.045">
            <joint name="index_j1"/>
            <geom name="index_middle" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <body name="index_distal" pos="0 0 0.028">
              <joint name="index_j2"/>
              <geom name="index_distal" fromto="0 0 0 0 0 0.016" size="0.008"/>
              <geom name="index_tip" type="sphere" pos="0 0 0.016" size="0.008" rgba="0.9 0.6 0.4 1"/>
              <site name="index_tip" pos="0 0 0.016"/>
            </body>
          </body>
        </body>
      </body>
      <body name="middle_base" pos="-0.01 0.0 0.05" euler="0.0000 0.0000 0.0000">
        <body name="middle_proximal">
          <joint name="middle_j0"/>
          <geom name="middle_proximal" fromto="0 0 0 0 0 0.048" size="0.008"/>
          <body name="middle_middle" pos="0 0 0.048">
            <joint name="middle_j1"/>
            <geom name="middle_middle" fromto="0 0 0 0 0 0.03" size="0.008"/>
            <body name="middle_distal" pos="0 0 0.03">
              <joint name="middle_j2"/>
              <geom name="middle_distal" fromto="0 0 0 0 0 0.017" size="0.008"/>
              <geom name="middle_tip" type="sphere" pos="0 0 0.017" size="0.008" rgba="0.9 0.6 0.4 1"/>
              <site name="middle_tip" pos="0 0 0.017"/>
            </body>
          </body>
        </body>
      </body>
      <body name="ring_base" pos="0.01 0.0 0.05" euler="0.0000 -0.0873 0.0000">
        <body name="ring_proximal">
          <joint name="ring_j0"/>
          <geom name="ring_proximal" fromto="0 0 0 0 0 0.045" size="0.008"/>
          <body name="ring_middle" pos="0 0 0.045">
            <joint name="ring_j1"/>
            <geom name="ring_middle" fromto="0 0 0 0 0 0.028" size="0.008"/>
            <body name="ring_distal" pos="0 0 0.028">
              <joint name="ring_j2"/>
              <geom name="ring_distal" fromto="0 0 0 0 0 0.016" size="0.008"/>
              <geom name="ring_tip" type="sphere" pos="0 0 0.016" size="0.008" rgba="0.9 0.6 0.4 1"/>
              <site name="ring_tip" pos="0 0 0.016"/>
            </body>
          </body>
        </body>
      </body>
      <body name="little_base" pos="0.03 0.0 0.05" euler="0.0000 -0.1745 0.0000">
        <body name="little_proximal">
          <joint name="little_j0"/>
          <geom name="little_proximal" fromto="0 0 0 0 0 0.038" size="0.008"/>
          <body name="little_middle" pos="0 0 0.038">
            <joint name="little_j1"/>
            <geom name="little_middle" fromto="0 0 0 0 0 0.024" size="0.008"/>
            <body name="little_distal" pos="0 0 0.024">
              <joint name="little_j2"/>
              <geom name="little_distal" fromto="0 0 0 0 0 0.014" size="0.008"/>
              <geom name="little_tip" type="sphere" pos="0 0 0.014" size="0.008" rgba="0.9 0.6 0.4 1"/>
              <site name="little_tip" pos="0 0 0.014"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <tendon>
    <fixed name="thumb_flexor"><joint joint="thumb_j0" coef="-0.012"/><joint joint="thumb_j1" coef="-0.008"/><joint joint="thumb_j2" coef="-0.005"/></fixed>
    <fixed name="thumb_extensor"><joint joint="thumb_j0" coef="0.005"/><joint joint="thumb_j1" coef="0.008"/><joint joint="thumb_j2" coef="0.012"/></fixed>
    <fixed name="index_flexor"><joint joint="index_j0" coef="-0.012"/><joint joint="index_j1" coef="-0.008"/><joint joint="index_j2" coef="-0.005"/></fixed>
    <fixed name="index_extensor"><joint joint="index_j0" coef="0.005"/><joint joint="index_j1" coef="0.008"/><joint joint="index_j2" coef="0.012"/></fixed>
    <fixed name="middle_flexor"><joint joint="middle_j0" coef="-0.012"/><joint joint="middle_j1" coef="-0.008"/><joint joint="middle_j2" coef="-0.005"/></fixed>
    <fixed name="middle_extensor"><joint joint="middle_j0" coef="0.005"/><joint joint="middle_j1" coef="0.008"/><joint joint="middle_j2" coef="0.012"/></fixed>
    <fixed name="ring_flexor"><joint joint="ring_j0" coef="-0.012"/><joint joint="ring_j1" coef="-0.008"/><joint joint="ring_j2" coef="-0.005"/></fixed>
    <fixed name="ring_extensor"><joint joint="ring_j0" coef="0.005"/><joint joint="ring_j1" coef="0.008"/><joint joint="ring_j2" coef="0.012"/></fixed>
    <fixed name="little_flexor"><joint joint="little_j0" coef="-0.012"/><joint joint="little_j1" coef="-0.008"/><joint joint="little_j2" coef="-0.005"/></fixed>
    <fixed name="little_extensor"><joint joint="little_j0" coef="0.005"/><joint joint="little_j1" coef="0.008"/><joint joint="little_j2" coef="0.012"/></fixed>
  </tendon>
  <actuator>
    <general name="thumb_flexor" tendon="thumb_flexor"/>
    <general name="thumb_extensor" tendon="thumb_extensor"/>
    <general name="index_flexor" tendon="index_flexor"/>
    <general name="index_extensor" tendon="index_extensor"/>
    <general name="middle_flexor" tendon="middle_flexor"/>
    <general name="middle_extensor" tendon="middle_extensor"/>
    <general name="ring_flexor" tendon="ring_flexor"/>
    <general name="ring_extensor" tendon="ring_extensor"/>
    <general name="little_flexor" tendon="little_flexor"/>
    <general name="little_extensor" tendon="little_extensor"/>
  </actuator>
</mujoco>
