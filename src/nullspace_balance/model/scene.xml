<!-- The scene: one arm (robots/<name>/arm.xml) with a two-hinge pendulum on its flange, three tracked
     obstacles, the floor. Placeholders (dollar-brace names) are filled by model/build.py from the
     validated configuration and the robot's spec; motors and sensors are generated from its joints. -->
<mujoco model="nullspace_balance">
  <compiler angle="radian" autolimits="true"/>
  <custom>
    <text name="robot" data="${robot_name}"/>
  </custom>
  <option timestep="${timestep_s}" integrator="implicitfast" gravity="0 0 -${gravity_m_s2}"/>
  <default>
    <joint damping="0" armature="0" frictionloss="0"/>
    <geom contype="2" conaffinity="1" rgba="0.85 0.85 0.88 1"/>
  </default>
  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.3 0.4 0.5" width="512" height="512"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="grid" contype="1" conaffinity="1"/>
${arm}
    <body name="obstacle" mocap="true" pos="${obstacle_x_m} ${obstacle_y_m} ${obstacle_z_m}">
      <geom name="obstacle_geom" type="sphere" size="${obstacle_radius_m}" contype="0" conaffinity="0"
            rgba="0.2 0.8 0.3 0.6"/>
    </body>
    <body name="obstacle2" mocap="true" pos="${obstacle_x_m} -${obstacle_y_m} ${obstacle_z_m}">
      <geom name="obstacle2_geom" type="sphere" size="${obstacle_radius_m}" contype="0" conaffinity="0"
            rgba="0.2 0.7 0.8 0.6"/>
    </body>
    <body name="obstacle3" mocap="true" pos="-${obstacle_x_m} ${obstacle_y_m} ${obstacle_z_m}">
      <geom name="obstacle3_geom" type="sphere" size="${obstacle_radius_m}" contype="0" conaffinity="0"
            rgba="0.8 0.7 0.2 0.6"/>
    </body>
  </worldbody>
  <keyframe>
    <key name="home" qpos="${home_qpos} ${initial_alpha_rad} ${initial_beta_rad}"/>
  </keyframe>
  <equality>
    <joint name="lock_alpha" joint1="pendulum_alpha" polycoef="0 0 0 0 0" active="${lock_active}" solref="${lock_timeconst_s} 1"/>
    <joint name="lock_beta" joint1="pendulum_beta" polycoef="0 0 0 0 0" active="${lock_active}" solref="${lock_timeconst_s} 1"/>
  </equality>
  <actuator>
${actuators}
  </actuator>
  <sensor>
${sensors}
    <jointpos name="tilt_alpha" joint="pendulum_alpha"/>
    <jointpos name="tilt_beta" joint="pendulum_beta"/>
  </sensor>
</mujoco>
