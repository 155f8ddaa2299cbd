<?xml version="1.0" encoding="utf-8"?>
<!-- The peg, included inside Fetch's robot0:gripper_link body (rlshape.envs.peg), so it
     is rigidly part of the gripper. Gripper-link frame: +x points out of the gripper
     (straight down with Fetch's fixed end-effector rotation), robot0:grip is at x = 0.02.
     A 3x3x15 cm box from x = -0.01 (between the fingers) to x = 0.14: the tip is
     12 cm below robot0:grip. -->
<mujoco>
	<body name="peg" pos="0 0 0">
		<geom name="peg" type="box" pos="0.065 0 0" size="0.075 0.015 0.015" mass="0.1" condim="3" material="peg_mat" priority="1" solref="0.004 1" solimp="0.99 0.999 0.001"></geom>
		<site name="peg_tip" pos="0.14 0 0" size="0.005" rgba="0 1 0 1"></site>
	</body>
</mujoco>
