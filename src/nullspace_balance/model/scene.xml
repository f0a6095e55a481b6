<!-- 7-DOF torque-sensing arm (LBR iiwa 14 class, DESIGN.md section 5) with a two-hinge pendulum on its flange.
     Placeholders (dollar-brace names) are filled from the validated configuration by model/build.py. -->
<mujoco model="nullspace_balance">
  <compiler angle="radian" autolimits="true"/>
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
    <body name="base" pos="0 0 0">
      <inertial pos="-0.1 0 0.07" mass="5.0" diaginertia="0.05 0.06 0.03"/>
      <geom name="collision_base" type="cylinder" size="0.09 0.075" pos="0 0 0.075" contype="0" conaffinity="0"/>
      <body name="link1" pos="0 0 0.1575">
        <inertial pos="0 -0.03 0.12" mass="5.76" diaginertia="0.0333 0.033 0.0123"/>
        <joint name="joint1" axis="0 0 1" range="-2.96706 2.96706"/>
        <geom name="collision_link1" type="capsule" fromto="0 0 0.02 0 0 0.2025" size="0.075"/>
        <body name="link2" pos="0 0 0.2025" quat="0 0 1 1">
          <inertial pos="0.0003 0.059 0.042" mass="6.35" diaginertia="0.0305 0.011 0.0304"/>
          <joint name="joint2" axis="0 0 1" range="-2.0944 2.0944"/>
          <geom name="collision_link2" type="capsule" fromto="0 0 0 0 0.2045 0" size="0.075"/>
          <body name="link3" pos="0 0.2045 0" quat="0 0 1 1">
            <inertial pos="0 0.03 0.13" mass="3.5" diaginertia="0.025 0.0238 0.0076"/>
            <joint name="joint3" axis="0 0 1" range="-2.96706 2.96706"/>
            <geom name="collision_link3" type="capsule" fromto="0 0 0.02 0 0 0.2155" size="0.07"/>
            <body name="link4" pos="0 0 0.2155" quat="1 1 0 0">
              <inertial pos="0 0.067 0.034" mass="3.5" diaginertia="0.017 0.006 0.0164"/>
              <joint name="joint4" axis="0 0 1" range="-2.0944 2.0944"/>
              <geom name="collision_link4" type="capsule" fromto="0 0 0 0 0.1845 0" size="0.07"/>
              <site name="elbow" pos="0 0 0" size="0.02" rgba="0.9 0.5 0.1 1"/>
              <body name="link5" pos="0 0.1845 0" quat="0 0 1 1">
                <inertial pos="0.0001 0.021 0.076" mass="3.5" diaginertia="0.01 0.0087 0.00449"/>
                <joint name="joint5" axis="0 0 1" range="-2.96706 2.96706"/>
                <geom name="collision_link5" type="capsule" fromto="0 0 0.02 0 0 0.2155" size="0.06"/>
                <body name="link6" pos="0 0 0.2155" quat="1 1 0 0">
                  <inertial pos="0 0.0006 0.0004" mass="1.8" diaginertia="0.0049 0.0036 0.0047"/>
                  <joint name="joint6" axis="0 0 1" range="-2.0944 2.0944"/>
                  <geom name="collision_link6" type="capsule" fromto="0 0 0 0 0.081 0" size="0.06"/>
                  <body name="link7" pos="0 0.081 0" quat="0 0 1 1">
                    <inertial pos="0 0 0.02" mass="1.2" diaginertia="0.001 0.001 0.001"/>
                    <joint name="joint7" axis="0 0 1" range="-3.05433 3.05433"/>
                    <geom name="collision_link7" type="cylinder" fromto="0 0 0 0 0 0.045" size="0.045"/>
                    <site name="flange" pos="0 0 0.045" size="0.01" rgba="0.1 0.6 0.9 1"/>
                    <body name="pendulum_rod" pos="0 0 0.045">
                      <joint name="pendulum_alpha" axis="1 0 0"/>
                      <joint name="pendulum_beta" axis="0 1 0"/>
                      <inertial pos="0 0 ${half_length_m}" mass="${rod_mass_kg}"
                                diaginertia="${rod_transverse_inertia_kg_m2} ${rod_transverse_inertia_kg_m2} ${rod_axial_inertia_kg_m2}"/>
                      <geom name="pendulum_geom" type="cylinder" fromto="0 0 0 0 0 ${rod_length_m}" size="${rod_radius_m}"
                            contype="0" conaffinity="0" rgba="0.8 0.2 0.2 1"/>
                      <site name="pendulum_tip" pos="0 0 ${rod_length_m}" size="0.012" rgba="0.8 0.2 0.2 1"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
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
    <key name="home" qpos="0 0.3 0 -0.9 0 -1.2 0 ${initial_alpha_rad} ${initial_beta_rad}"/>
  </keyframe>
  <equality>
    <joint name="lock_alpha" joint1="pendulum_alpha" polycoef="0 0 0 0 0" active="${lock_active}" solref="${lock_timeconst_s} 1"/>
    <joint name="lock_beta" joint1="pendulum_beta" polycoef="0 0 0 0 0" active="${lock_active}" solref="${lock_timeconst_s} 1"/>
  </equality>
  <actuator>
    <motor name="motor1" joint="joint1" ctrlrange="-320 320"/>
    <motor name="motor2" joint="joint2" ctrlrange="-320 320"/>
    <motor name="motor3" joint="joint3" ctrlrange="-176 176"/>
    <motor name="motor4" joint="joint4" ctrlrange="-176 176"/>
    <motor name="motor5" joint="joint5" ctrlrange="-110 110"/>
    <motor name="motor6" joint="joint6" ctrlrange="-40 40"/>
    <motor name="motor7" joint="joint7" ctrlrange="-40 40"/>
  </actuator>
  <sensor>
    <jointpos name="encoder1" joint="joint1"/>
    <jointpos name="encoder2" joint="joint2"/>
    <jointpos name="encoder3" joint="joint3"/>
    <jointpos name="encoder4" joint="joint4"/>
    <jointpos name="encoder5" joint="joint5"/>
    <jointpos name="encoder6" joint="joint6"/>
    <jointpos name="encoder7" joint="joint7"/>
    <jointvel name="velocity1" joint="joint1"/>
    <jointvel name="velocity2" joint="joint2"/>
    <jointvel name="velocity3" joint="joint3"/>
    <jointvel name="velocity4" joint="joint4"/>
    <jointvel name="velocity5" joint="joint5"/>
    <jointvel name="velocity6" joint="joint6"/>
    <jointvel name="velocity7" joint="joint7"/>
    <jointactuatorfrc name="torque1" joint="joint1"/>
    <jointactuatorfrc name="torque2" joint="joint2"/>
    <jointactuatorfrc name="torque3" joint="joint3"/>
    <jointactuatorfrc name="torque4" joint="joint4"/>
    <jointactuatorfrc name="torque5" joint="joint5"/>
    <jointactuatorfrc name="torque6" joint="joint6"/>
    <jointactuatorfrc name="torque7" joint="joint7"/>
    <jointpos name="tilt_alpha" joint="pendulum_alpha"/>
    <jointpos name="tilt_beta" joint="pendulum_beta"/>
  </sensor>
</mujoco>
