<!--
  Panda-like arm on a table with a cube, a bin and a goal marker. Built from primitive geoms only
  (no meshes, nothing to fetch).

  Kinematic chain: the Franka Emika Panda's (modified DH, Franka documentation): d1 = 0.333,
  d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange d = 0.107; hand rotated
  -45 deg about the flange z axis; TCP ("ee_site") 0.1034 m beyond the flange, between the pads.
  Joint limits: the Panda's published position limits. Link masses and diagonal inertias are
  approximations of the published identified values. Velocity/acceleration/jerk limits are not
  MJCF concepts; they live in corridor_arm::ArmLimits::panda().

  Actuation: one position servo per arm joint (kp/kv as in MuJoCo Menagerie's Panda, force ranges
  = the Panda's torque limits 87/12 N m), gravity compensated through body gravcomp (the real
  Panda's controller compensates gravity too). Parallel gripper: two slide joints coupled by an
  equality, one position servo on the opening of each finger (0 = closed, 0.04 = open).

  World: the table top is the plane z = 0, the arm base sits at the origin, x points away from
  the robot.
-->
<mujoco model="corridor_panda_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="panda">
      <joint armature="0.1" damping="1" axis="0 0 1"/>
      <geom type="capsule" contype="0" conaffinity="0" group="1" density="0" rgba="0.92 0.92 0.95 1"/>
      <default class="finger">
        <joint type="slide" axis="0 1 0" range="0 0.04" armature="0.01" damping="2"/>
        <geom type="box" contype="1" conaffinity="1" group="0" friction="1.5 0.01 0.0005"
              condim="4" solref="0.004 1" rgba="0.2 0.2 0.2 1"/>
      </default>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.4 0.3" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="8 8"/>
    <!-- Rendering only: a light backdrop and an opaque, self-lit goal marker, so the goal stands out
         in the camera views (a translucent marker against a black background was a few dark pixels
         there; docs/vision.md). -->
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.78 0.82 0.88" rgb2="0.45 0.48 0.52" width="32" height="32"/>
    <material name="goal" rgba="0.1 1 0.1 1" emission="0.6"/>
  </asset>

  <!-- Rendering only (no effect on the physics): no shadow map and no multisampling, which cost
       ~20 ms a frame in Mesa's software rasterizer against ~1.3 ms without (docs/vision.md). -->
  <visual>
    <quality shadowsize="0" offsamples="0"/>
  </visual>

  <worldbody>
    <!-- The camera node's two fixed views (docs/vision.md): the workspace from beyond the table's
         far edge, and from the side, where the gripper's height shows. -->
    <camera name="front" pos="1.15 0 0.95" xyaxes="0 1 0 -0.7627 0 0.6468" fovy="48"/>
    <camera name="side" pos="0.5 -0.95 0.45" xyaxes="1 0 0 0 0.2545 0.9671" fovy="48"/>
    <light pos="0.5 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="table" type="box" pos="0.4 0 -0.02" size="0.6 0.6 0.02" material="table"
          friction="0.6 0.005 0.0001"/>

    <body name="link0" childclass="panda" gravcomp="1">
      <inertial mass="0.63" pos="-0.041 0 0.05" diaginertia="0.0032 0.0039 0.0043"/>
      <geom name="link0_g" type="cylinder" size="0.07 0.07" pos="0 0 0.07"/>
      <body name="link1" pos="0 0 0.333" gravcomp="1">
        <inertial mass="4.97" pos="0.0039 0.0021 -0.0476" diaginertia="0.7034 0.7066 0.0091"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_g" size="0.06" fromto="0 0 -0.19 0 0 -0.03"/>
        <body name="link2" quat="1 -1 0 0" gravcomp="1">
          <inertial mass="0.647" pos="-0.0031 -0.0287 0.0035" diaginertia="0.0080 0.0281 0.0260"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_g" size="0.06" fromto="0 0 0 0 -0.2 0"/>
          <body name="link3" pos="0 -0.316 0" quat="1 1 0 0" gravcomp="1">
            <inertial mass="3.229" pos="0.0275 0.0393 -0.0665" diaginertia="0.0372 0.0362 0.0108"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_g" size="0.055" fromto="0 0 -0.12 0 0 0"/>
            <geom name="link3_g2" size="0.055" fromto="0 0 0 0.0825 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="1 1 0 0" gravcomp="1">
              <inertial mass="3.588" pos="-0.0532 0.1044 0.0275" diaginertia="0.0259 0.0196 0.0283"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_g" size="0.055" fromto="0 0 0 -0.0825 0.0825 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="1 -1 0 0" gravcomp="1">
                <inertial mass="1.226" pos="-0.0120 0.0411 -0.0384" diaginertia="0.0355 0.0295 0.0086"/>
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_g" size="0.05" fromto="0 0 -0.25 0 0 -0.02"/>
                <geom name="link5_g2" size="0.04" fromto="0 0.02 -0.25 0 0.08 -0.05"/>
                <body name="link6" quat="1 1 0 0" gravcomp="1">
                  <inertial mass="1.667" pos="0.0601 -0.0141 -0.0105" diaginertia="0.0020 0.0044 0.0054"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_g" size="0.05" fromto="0 0 -0.02 0.088 0 0"/>
                  <body name="link7" pos="0.088 0 0" quat="1 1 0 0" gravcomp="1">
                    <inertial mass="0.735" pos="0.0105 -0.0043 0.0616" diaginertia="0.0125 0.0100 0.0048"/>
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_g" type="cylinder" size="0.045 0.03" pos="0 0 0.077"/>
                    <body name="hand" pos="0 0 0.107" quat="0.9238795 0 0 -0.3826834" gravcomp="1">
                      <inertial mass="0.73" pos="-0.01 0 0.03" diaginertia="0.001 0.0025 0.0017"/>
                      <geom name="hand_g" type="box" size="0.022 0.1 0.025" pos="0 0 0.03"
                            contype="1" conaffinity="1" group="0" rgba="0.85 0.85 0.9 1"/>
                      <site name="ee_site" pos="0 0 0.1034" size="0.006" rgba="1 0.5 0 1"/>
                      <body name="left_finger" pos="0 0 0.0584" gravcomp="1">
                        <inertial mass="0.015" pos="0 0.01 0.027" diaginertia="2.4e-06 2.4e-06 7.5e-07"/>
                        <joint name="finger_joint1" class="finger"/>
                        <geom name="left_pad" class="finger" size="0.01 0.006 0.027" pos="0 0.006 0.027"/>
                      </body>
                      <body name="right_finger" pos="0 0 0.0584" quat="0 0 0 1" gravcomp="1">
                        <inertial mass="0.015" pos="0 0.01 0.027" diaginertia="2.4e-06 2.4e-06 7.5e-07"/>
                        <joint name="finger_joint2" class="finger"/>
                        <geom name="right_pad" class="finger" size="0.01 0.006 0.027" pos="0 0.006 0.027"/>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>

    <!-- Task objects. The cube is free; the bin and the goal marker are mocap bodies placed per
         episode by the task's seeded randomization. -->
    <body name="cube" pos="0.5 0 0.025">
      <freejoint name="cube_joint"/>
      <geom name="cube_g" type="box" size="0.025 0.025 0.025" mass="0.1" rgba="0.85 0.2 0.2 1"
            friction="1 0.005 0.0001" condim="4"/>
    </body>
    <body name="bin" mocap="true" pos="0.5 0.3 0">
      <geom name="bin_floor" type="box" size="0.08 0.08 0.004" pos="0 0 0.004" rgba="0.2 0.4 0.8 1"/>
      <geom name="bin_wall_px" type="box" size="0.004 0.08 0.025" pos="0.076 0 0.025" rgba="0.2 0.4 0.8 1"/>
      <geom name="bin_wall_nx" type="box" size="0.004 0.08 0.025" pos="-0.076 0 0.025" rgba="0.2 0.4 0.8 1"/>
      <geom name="bin_wall_py" type="box" size="0.08 0.004 0.025" pos="0 0.076 0.025" rgba="0.2 0.4 0.8 1"/>
      <geom name="bin_wall_ny" type="box" size="0.08 0.004 0.025" pos="0 -0.076 0.025" rgba="0.2 0.4 0.8 1"/>
    </body>
    <body name="goal" mocap="true" pos="0.5 -0.2 0.001">
      <site name="goal_site" type="sphere" size="0.03" material="goal"/>
    </body>
  </worldbody>

  <contact>
    <exclude body1="left_finger" body2="right_finger"/>
  </contact>

  <equality>
    <joint joint1="finger_joint1" joint2="finger_joint2" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>

  <actuator>
    <position name="act1" joint="joint1" kp="4500" kv="450" ctrlrange="-2.8973 2.8973" forcerange="-87 87"/>
    <position name="act2" joint="joint2" kp="4500" kv="450" ctrlrange="-1.7628 1.7628" forcerange="-87 87"/>
    <position name="act3" joint="joint3" kp="3500" kv="350" ctrlrange="-2.8973 2.8973" forcerange="-87 87"/>
    <position name="act4" joint="joint4" kp="3500" kv="350" ctrlrange="-3.0718 -0.0698" forcerange="-87 87"/>
    <position name="act5" joint="joint5" kp="2000" kv="200" ctrlrange="-2.8973 2.8973" forcerange="-12 12"/>
    <position name="act6" joint="joint6" kp="2000" kv="200" ctrlrange="-0.0175 3.7525" forcerange="-12 12"/>
    <position name="act7" joint="joint7" kp="2000" kv="200" ctrlrange="-2.8973 2.8973" forcerange="-12 12"/>
    <position name="gripper" joint="finger_joint1" kp="400" kv="10" ctrlrange="0 0.04" forcerange="-40 40"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0 0 -2.3562 0 1.5708 0.7854 0.04 0.04 0.5 0 0.025 1 0 0 0"
         ctrl="0 0 0 -2.3562 0 1.5708 0.7854 0.04"/>
  </keyframe>
</mujoco>
