<!-- A box torso with two legs whose motors' control ranges are not symmetric about 0: the hip
     pushes one way only (ctrlrange 0 2), the knee more one way than the other (-3 1). Tests that
     actions span [low, high] per dimension. -->
<mujoco model="one_sided">
  <compiler angle="degree" inertiafromgeom="true"/>
  <default>
    <joint limited="true" damping="1" stiffness="40"/>
    <geom type="capsule" size="0.04" density="500"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="10 10 0.1"/>
    <body name="torso" pos="0 0 0.35">
      <freejoint name="root"/>
      <geom name="torso" type="box" size="0.2 0.12 0.05"/>
      <body name="leg" pos="0.2 0 0">
        <joint name="hip" type="hinge" axis="0 1 0" range="-40 40"/>
        <geom fromto="0 0 0 0.1 0 -0.1"/>
        <body pos="0.1 0 -0.1">
          <joint name="knee" type="hinge" axis="0 1 0" range="-30 30"/>
          <geom fromto="0 0 0 0 0 -0.2"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="hip" joint="hip" gear="10" ctrllimited="true" ctrlrange="0 2"/>
    <motor name="knee" joint="knee" gear="10" ctrllimited="true" ctrlrange="-3 1"/>
  </actuator>
</mujoco>
