<!-- UR3e built from Universal Robots' published DH parameters (d1 0.15185, a2 -0.24355,
     a3 -0.2132, d4 0.13105, d5 0.08535, d6 0.0921; alpha pi/2, 0, 0, pi/2, -pi/2, 0) and link
     masses. Each body frame is a DH frame; each hinge turns about its body's z axis.
     Capsules are visual only: in this task nothing touches the arm, only the tool. -->
<mujoco model="ur3e">
  <compiler angle="radian" autolimits="true"/>

  <default>
    <default class="ur3e">
      <joint axis="0 0 1" range="-6.2832 6.2832" damping="2" armature="0.1"/>
      <!-- Stiff joint servos emulate the controller's tight tracking; kv damps them. The force
           ranges are the UR3e's joint torque ratings (56 Nm base to elbow, 28 Nm wrists). -->
      <position kp="4000" kv="120" forcerange="-56 56"/>
      <default class="visual">
        <geom type="capsule" contype="0" conaffinity="0" group="1" density="0" rgba="0.7 0.72 0.75 1"/>
      </default>
      <default class="wrist">
        <position kp="1500" kv="40" forcerange="-28 28"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="base" childclass="ur3e">
      <geom class="visual" type="cylinder" size="0.064 0.04" pos="0 0 0.04" rgba="0.3 0.3 0.32 1"/>
      <body name="shoulder_link" gravcomp="1">
        <inertial pos="0 0 0.1" mass="1.98" diaginertia="0.0081 0.0081 0.0056"/>
        <joint name="shoulder_pan"/>
        <geom class="visual" fromto="0 0 0.06 0 0 0.16" size="0.045"/>
        <body name="upper_arm_link" pos="0 0 0.15185" quat="0.70710678 0.70710678 0 0" gravcomp="1">
          <inertial pos="-0.121 0 0.12" mass="3.4445" diaginertia="0.0217 0.0217 0.0061"/>
          <joint name="shoulder_lift"/>
          <geom class="visual" fromto="0 0 0.12 -0.24355 0 0.12" size="0.04"/>
          <geom class="visual" fromto="0 0 0 0 0 0.12" size="0.045"/>
          <body name="forearm_link" pos="-0.24355 0 0" gravcomp="1">
            <inertial pos="-0.107 0 0.027" mass="1.437" diaginertia="0.0065 0.0065 0.0025"/>
            <joint name="elbow" range="-3.1416 3.1416"/>
            <geom class="visual" fromto="0 0 0.027 -0.2132 0 0.027" size="0.035"/>
            <body name="wrist_1_link" pos="-0.2132 0 0" gravcomp="1">
              <inertial pos="0 0 0.11" mass="0.871" diaginertia="0.0016 0.0016 0.0012"/>
              <joint name="wrist_1" class="wrist"/>
              <geom class="visual" fromto="0 0 0.03 0 0 0.13105" size="0.032"/>
              <body name="wrist_2_link" pos="0 0 0.13105" quat="0.70710678 0.70710678 0 0" gravcomp="1">
                <inertial pos="0 0 0.08" mass="0.805" diaginertia="0.0016 0.0016 0.0012"/>
                <joint name="wrist_2" class="wrist"/>
                <geom class="visual" fromto="0 0 0 0 0 0.08535" size="0.032"/>
                <body name="wrist_3_link" pos="0 0 0.08535" quat="0.70710678 -0.70710678 0 0" gravcomp="1">
                  <inertial pos="0 0 0.07" mass="0.261" diaginertia="0.0002 0.0002 0.0002"/>
                  <joint name="wrist_3"/>
                  <geom class="visual" fromto="0 0 0.02 0 0 0.0921" size="0.032" rgba="0.25 0.25 0.28 1"/>
                  <!-- The tool flange; the tool (gripper, cameras) is attached here by sim/scene.py. -->
                  <body name="flange" pos="0 0 0.0921" gravcomp="1"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <keyframe>
    <!-- Tool pointing straight down, TCP about 0.15 m above the table at (0, 0.3): above the box. -->
    <key name="home" qpos="-2.023 -1.688 1.742 -1.625 -1.571 -0.452" ctrl="-2.023 -1.688 1.742 -1.625 -1.571 -0.452"/>
  </keyframe>

  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" class="ur3e"/>
    <position name="shoulder_lift" joint="shoulder_lift" class="ur3e"/>
    <position name="elbow" joint="elbow" class="ur3e"/>
    <position name="wrist_1" joint="wrist_1" class="wrist"/>
    <position name="wrist_2" joint="wrist_2" class="wrist"/>
    <position name="wrist_3" joint="wrist_3" class="wrist"/>
  </actuator>
</mujoco>
