<!-- KUKA LBR iiwa 14 R820 class arm (DESIGN.md section 5): the body tree only. model/build.py pastes it
     into the scene, mounts the rod at the flange (the dollar-brace pendulum placeholder) and generates
     motors and sensors. -->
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
                    <body name="pendulum_rod" pos="0 0 0.045">${pendulum}</body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
