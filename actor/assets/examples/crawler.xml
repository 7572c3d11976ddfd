<!-- A small four-legged crawler: `cemd-actor bench / render` with env mjcf:actor/assets/examples/crawler.xml.
     A free box torso and four legs, each a hip (about z) and a knee (about y), driven by <motor>
     actuators. Local coordinates, angles in degrees (MJCF defaults). Masses come from the geoms
     at density 1000 (compiler inertiafromgeom). -->
<mujoco model="crawler">
  <compiler angle="degree" inertiafromgeom="true"/>
  <default>
    <joint limited="true" damping="1" stiffness="40"/>
    <geom type="capsule" size="0.04" density="500"/>
    <motor ctrllimited="true" ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1"/>
    <body name="torso" pos="0 0 0.35">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.2 0.12 0.05"/>
      <body name="front_left" pos="0.2 0.12 0">
        <joint name="fl_hip" type="hinge" axis="0 0 1" range="-40 40"/>
        <geom fromto="0 0 0 0.1 0.1 0"/>
        <body pos="0.1 0.1 0">
          <joint name="fl_knee" type="hinge" axis="-1 1 0" range="-15 30"/>
          <geom fromto="0 0 0 0.1 0.1 -0.25"/>
        </body>
      </body>
      <body name="front_right" pos="0.2 -0.12 0">
        <joint name="fr_hip" type="hinge" axis="0 0 1" range="-40 40"/>
        <geom fromto="0 0 0 0.1 -0.1 0"/>
        <body pos="0.1 -0.1 0">
          <joint name="fr_knee" type="hinge" axis="1 1 0" range="-15 30"/>
          <geom fromto="0 0 0 0.1 -0.1 -0.25"/>
        </body>
      </body>
      <body name="back_left" pos="-0.2 0.12 0">
        <joint name="bl_hip" type="hinge" axis="0 0 1" range="-40 40"/>
        <geom fromto="0 0 0 -0.1 0.1 0"/>
        <body pos="-0.1 0.1 0">
          <joint name="bl_knee" type="hinge" axis="-1 -1 0" range="-15 30"/>
          <geom fromto="0 0 0 -0.1 0.1 -0.25"/>
        </body>
      </body>
      <body name="back_right" pos="-0.2 -0.12 0">
        <joint name="br_hip" type="hinge" axis="0 0 1" range="-40 40"/>
        <geom fromto="0 0 0 -0.1 -0.1 0"/>
        <body pos="-0.1 -0.1 0">
          <joint name="br_knee" type="hinge" axis="1 -1 0" range="-15 30"/>
          <geom fromto="0 0 0 -0.1 -0.1 -0.25"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="fl_hip" joint="fl_hip" gear="10"/>
    <motor name="fl_knee" joint="fl_knee" gear="10"/>
    <motor name="fr_hip" joint="fr_hip" gear="10"/>
    <motor name="fr_knee" joint="fr_knee" gear="10"/>
    <motor name="bl_hip" joint="bl_hip" gear="10"/>
    <motor name="bl_knee" joint="bl_knee" gear="10"/>
    <motor name="br_hip" joint="br_hip" gear="10"/>
    <motor name="br_knee" joint="br_knee" gear="10"/>
  </actuator>
</mujoco>
