<mujoco model="broken">
  <worldbody>
    <body name="torso" pos="0 0 1">
      <geom type="sphere" size="0.1"/>
  </worldbody>
</mujoco>
