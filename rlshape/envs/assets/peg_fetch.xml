<?xml version="1.0" encoding="utf-8"?>
<!-- PegInsertion on gymnasium-robotics' Fetch robot (rlshape.envs.peg).

     A template: rlshape.envs.peg fills in the dollar-brace placeholders at load time with
     absolute paths into the installed gymnasium_robotics package (its Fetch
     shared.xml, meshes and textures) and writes the result, together with a copy
     of Fetch's robot.xml that has peg_fetch_peg.xml included in
     robot0:gripper_link, to a temporary directory.

     Scene = Fetch's pick_and_place.xml without the block: floor, Fetch robot
     (mocap robot0:mocap welded to robot0:gripper_link, from shared.xml), table
     (top at z = 0.4), plus a square hole (4 box walls, inner half-width 2.5 cm,
     6 cm deep) centred at (1.30, 0.75) on the table. Geometry in metres. -->
<mujoco model="rlshape_peg_insertion_fetch">
	<compiler angle="radian" coordinate="local" meshdir="${mesh_dir}" texturedir="${texture_dir}"></compiler>
	<option timestep="0.002">
		<flag warmstart="enable"></flag>
	</option>

	<include file="${fetch_dir}/shared.xml"></include>

	<asset>
		<material name="hole_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.2 0.4 0.8 1"></material>
		<material name="peg_mat" specular="0" shininess="0.5" reflectance="0" rgba="0.9 0.6 0.1 1"></material>
	</asset>

	<worldbody>
		<geom name="floor0" pos="0.8 0.75 0" size="0.85 0.7 1" type="plane" condim="3" material="floor_mat"></geom>
		<body name="floor0" pos="0.8 0.75 0">
			<site name="target0" pos="0 0 0.5" size="0.02 0.02 0.02" rgba="1 0 0 1" type="sphere"></site>
		</body>

		<include file="${robot_xml}"></include>

		<body pos="1.3 0.75 0.2" name="table0">
			<geom size="0.25 0.35 0.2" type="box" mass="2000" material="table_mat"></geom>
		</body>

		<!-- hole: inner half-width 0.025 (peg half-width 0.015 -> 1 cm clearance), depth 0.06 -->
		<body name="hole" pos="1.3 0.75 0.43">
			<geom name="wall_px" type="box" pos="0.0425 0 0" size="0.0175 0.06 0.03" material="hole_mat" condim="3"></geom>
			<geom name="wall_nx" type="box" pos="-0.0425 0 0" size="0.0175 0.06 0.03" material="hole_mat" condim="3"></geom>
			<geom name="wall_py" type="box" pos="0 0.0425 0" size="0.025 0.0175 0.03" material="hole_mat" condim="3"></geom>
			<geom name="wall_ny" type="box" pos="0 -0.0425 0" size="0.025 0.0175 0.03" material="hole_mat" condim="3"></geom>
			<site name="goal" pos="0 0 -0.03" size="0.005" rgba="1 0 0 1"></site>
		</body>

		<light directional="true" ambient="0.2 0.2 0.2" diffuse="0.8 0.8 0.8" specular="0.3 0.3 0.3" castshadow="false" pos="0 0 4" dir="0 0 -1" name="light0"></light>
	</worldbody>

	<contact>
		<!-- the peg is part of the gripper (a child body of robot0:gripper_link): the
		     fingers clamp it visually, they do not push on it -->
		<exclude body1="peg" body2="robot0:r_gripper_finger_link"></exclude>
		<exclude body1="peg" body2="robot0:l_gripper_finger_link"></exclude>
	</contact>

	<actuator>
		<position ctrllimited="true" ctrlrange="0 0.2" joint="robot0:l_gripper_finger_joint" kp="30000" name="robot0:l_gripper_finger_joint" user="1"></position>
		<position ctrllimited="true" ctrlrange="0 0.2" joint="robot0:r_gripper_finger_joint" kp="30000" name="robot0:r_gripper_finger_joint" user="1"></position>
	</actuator>
</mujoco>
