<!-- PegInsertion (thesis Table 5.1): a simplified Fetch-like scene for rlshape.envs.peg.
     A mocap-driven gripper (3 slide joints, welded to a mocap body exactly like
     gymnasium-robotics' Fetch end effector, 20 substeps of 2 ms per env step)
     holds a rigid square peg; a square hole (4 walls) sits on the table.
     Geometry in metres, same table height/frame as Fetch (table top z = 0.4). -->
<mujoco model="rlshape_peg_insertion">
  <compiler angle="radian" coordinate="local" inertiafromgeom="true"/>
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast"/>
  <default>
    <geom condim="3" friction="0.5 0.005 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <joint damping="10" armature="0.01"/>
  </default>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="3 3 0.1" rgba="0.8 0.8 0.8 1"/>
    <body name="table" pos="1.3 0.75 0.2">
      <geom name="table" type="box" size="0.3 0.4 0.2" rgba="0.6 0.5 0.4 1"/>
    </body>
    <!-- hole: inner half-width 0.025 (peg half-width 0.015 -> 1 cm clearance), depth 0.06 -->
    <body name="hole" pos="1.3 0.75 0.43">
      <geom name="wall_px" type="box" pos="0.0425 0 0" size="0.0175 0.06 0.03" rgba="0.2 0.4 0.8 1"/>
      <geom name="wall_nx" type="box" pos="-0.0425 0 0" size="0.0175 0.06 0.03" rgba="0.2 0.4 0.8 1"/>
      <geom name="wall_py" type="box" pos="0 0.0425 0" size="0.025 0.0175 0.03" rgba="0.2 0.4 0.8 1"/>
      <geom name="wall_ny" type="box" pos="0 -0.0425 0" size="0.025 0.0175 0.03" rgba="0.2 0.4 0.8 1"/>
      <site name="goal" pos="0 0 -0.03" size="0.005" rgba="1 0 0 1"/>
    </body>
    <body name="mocap" mocap="true" pos="1.15 0.6 0.55">
      <geom type="box" size="0.005 0.005 0.005" contype="0" conaffinity="0" rgba="0 0 0 0"/>
    </body>
    <body name="gripper" pos="0 0 0" gravcomp="1">
      <joint name="slide_x" type="slide" axis="1 0 0"/>
      <joint name="slide_y" type="slide" axis="0 1 0"/>
      <joint name="slide_z" type="slide" axis="0 0 1"/>
      <geom name="hand" type="box" size="0.03 0.03 0.02" mass="0.5" rgba="0.3 0.3 0.3 1"/>
      <geom name="peg" type="box" pos="0 0 -0.07" size="0.015 0.015 0.05" mass="0.1" rgba="0.9 0.6 0.1 1"/>
      <site name="grip" pos="0 0 0" size="0.005"/>
      <site name="peg_tip" pos="0 0 -0.12" size="0.005" rgba="0 1 0 1"/>
    </body>
  </worldbody>
  <equality>
    <weld body1="mocap" body2="gripper" relpose="0 0 0 1 0 0 0" solref="0.02 1" solimp="0.9 0.95 0.001"/>
  </equality>
</mujoco>
