<mujoco model="global">
  <compiler coordinate="global"/>
  <worldbody>
    <body name="torso" pos="0 0 1">
      <freejoint/>
      <geom type="sphere" size="0.1"/>
      <body name="arm">
        <joint name="elbow" type="hinge" pos="0 0 1" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 1 0.3 0 1" size="0.03"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor joint="elbow" gear="10"/></actuator>
</mujoco>
