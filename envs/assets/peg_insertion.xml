<!-- SawyerPegInsertion for MJX: a 7-DOF torque-driven arm of capsules with a peg in its tool frame
     and a hole made of boxes on a table (in the spirit of mjrl's PegEnv, written for MJX-JAX).
     Contacts: only the peg against the table and the four walls of the hole (explicit pairs), so
     the constraint solver sees at most a few contacts. Gravity is off, as in mjrl. The hole is a
     mocap body: its position is per-episode state, not a model constant. -->
<mujoco model="peg_insertion">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" gravity="0 0 0" integrator="Euler" iterations="4" ls_iterations="6"
          cone="pyramidal">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <joint type="hinge" damping="2" armature="0.05"/>
    <geom contype="0" conaffinity="0" friction="1 0.005 0.0001" solref="0.02 1"/>
    <motor ctrlrange="-1 1"/>
  </default>
  <worldbody>
    <geom name="table" type="box" pos="0.6 0 -0.95" size="0.5 0.7 0.05"/>
    <body name="hole" mocap="true" pos="0.65 0 -0.9">
      <!-- a square hole of half-width 0.05, 0.1 deep; the body origin is the hole's bottom centre -->
      <geom name="wall_px" type="box" pos="0.1 0 0.05" size="0.05 0.15 0.05"/>
      <geom name="wall_nx" type="box" pos="-0.1 0 0.05" size="0.05 0.15 0.05"/>
      <geom name="wall_py" type="box" pos="0 0.1 0.05" size="0.05 0.05 0.05"/>
      <geom name="wall_ny" type="box" pos="0 -0.1 0.05" size="0.05 0.05 0.05"/>
      <site name="target" pos="0 0 0" size="0.01"/>
    </body>
    <body name="shoulder_pan" pos="0 0 0">
      <joint name="shoulder_pan" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 -0.1 0 0 0.1" size="0.08" mass="4"/>
      <body name="shoulder_lift" pos="0.1 0 0">
        <joint name="shoulder_lift" axis="0 1 0"/>
        <geom type="capsule" fromto="0 -0.08 0 0 0.08 0" size="0.07" mass="2"/>
        <body name="upper_arm" pos="0 0 0">
          <joint name="upper_arm_roll" axis="1 0 0"/>
          <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.05" mass="2"/>
          <body name="elbow" pos="0.4 0 0">
            <joint name="elbow_flex" axis="0 1 0"/>
            <geom type="capsule" fromto="0 -0.05 0 0 0.05 0" size="0.05" mass="0.5"/>
            <body name="forearm" pos="0 0 0">
              <joint name="forearm_roll" axis="1 0 0"/>
              <geom type="capsule" fromto="0 0 0 0.32 0 0" size="0.04" mass="1"/>
              <body name="wrist" pos="0.32 0 0">
                <joint name="wrist_flex" axis="0 1 0"/>
                <geom type="sphere" size="0.04" mass="0.3"/>
                <body name="tool" pos="0 0 0">
                  <joint name="wrist_roll" axis="1 0 0"/>
                  <geom type="capsule" fromto="0 0 0 0.05 0 0" size="0.03" mass="0.2"/>
                  <body name="peg" pos="0.05 0 0">
                    <!-- capsule, not cylinder: MJX-JAX has no cylinder-box collision -->
                    <geom name="peg" type="capsule" fromto="0.028 0 0 0.272 0 0" size="0.028"
                          mass="0.1"/>
                    <site name="peg_tip" pos="0.3 0 0" size="0.01"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <contact>
    <pair geom1="peg" geom2="table"/>
    <pair geom1="peg" geom2="wall_px"/>
    <pair geom1="peg" geom2="wall_nx"/>
    <pair geom1="peg" geom2="wall_py"/>
    <pair geom1="peg" geom2="wall_ny"/>
  </contact>
  <actuator>
    <motor name="shoulder_pan" joint="shoulder_pan" gear="20"/>
    <motor name="shoulder_lift" joint="shoulder_lift" gear="20"/>
    <motor name="upper_arm_roll" joint="upper_arm_roll" gear="20"/>
    <motor name="elbow_flex" joint="elbow_flex" gear="20"/>
    <motor name="forearm_roll" joint="forearm_roll" gear="10"/>
    <motor name="wrist_flex" joint="wrist_flex" gear="10"/>
    <motor name="wrist_roll" joint="wrist_roll" gear="10"/>
  </actuator>
</mujoco>
