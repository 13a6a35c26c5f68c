<!-- SawyerPegInsertion as the paper's authors ran it: our own MJCF written from the facts of their
     public PegEnv (mjrl, noisy-sensor version; see the peg task's docstring), not a copy of it.

     A PR2-style 7-DOF right arm of capsules and spheres, torque motors (gear 20 on the shoulder
     pan, 10 on the others, controls in [-1, 1]), joint limits, gravity off, RK4 at 0.01 s (the
     task takes 2 substeps per control step), 20 solver iterations. Masses and inertias come from
     the geoms at MuJoCo's default density (the peg 2000). Geoms without a joint of their own (upper
     arm, forearm, palm, fingers) sit on the jointed body that carries them: the same rigid
     bodies and inertias, fewer kinematic stages.

     Contacts by contype/conaffinity as in theirs: arm geoms (contype 0, conaffinity 1) touch the
     table and the walls (contype 1), not each other; the peg (contype 2) touches the table and the
     walls, not the arm.

     The hole: a 0.066 m square opening, 0.1 m deep (5 mm clearance around the 0.028 m radius peg),
     bottom target at (0, 0.29, -0.5) before the per-episode shift in y. Two mocap bodies carry the
     walls so that the hole is per-episode state rather than a model constant: "hole" (the walls
     across y and the target site; it moves in x, y and z) and "sides" (the two long walls along y;
     it moves in x and z only, as those walls span every hole position). In their model a thin plate
     (half-sizes 0.01, 0.003, 0.05) stands at (0, 0.266, -0.47); for every hole y in [0.3, 0.5] it
     lies inside the near wall, so it is left out.

     The peg is a cylinder, which C MuJoCo collides with boxes; MJX-JAX has no cylinder-box pair,
     so the MJX build swaps in a capsule of the same radius and length (envs/peg.py says so). -->
<mujoco model="peg_insertion_authors">
  <compiler angle="radian" inertiafromgeom="true" autolimits="true"/>
  <option timestep="0.01" gravity="0 0 0" integrator="RK4" iterations="20"/>
  <default>
    <joint type="hinge" armature="0.04" damping="1" limited="true"/>
    <geom friction="0.5 0.1 0.1" margin="0.002" condim="1" contype="0" conaffinity="1"/>
    <default class="static">
      <geom contype="1" conaffinity="1" rgba="0.94 0.97 1 1"/>
    </default>
  </default>
  <worldbody>
    <geom name="table" class="static" type="box" pos="0 0.3 -0.55" size="0.2 0.2 0.05"/>
    <body name="sides" mocap="true" pos="0 0.3 -0.5">
      <geom name="wall_px" class="static" type="box" pos="0.216 0 0.05" size="0.183 0.3 0.05"/>
      <geom name="wall_nx" class="static" type="box" pos="-0.216 0 0.05" size="0.183 0.3 0.05"/>
    </body>
    <body name="hole" mocap="true" pos="0 0.29 -0.5">
      <geom name="wall_py" class="static" type="box" pos="0 0.226 0.05" size="0.032 0.183 0.05"/>
      <geom name="wall_ny" class="static" type="box" pos="0 -0.206 0.05" size="0.032 0.183 0.05"/>
      <site name="target" pos="0 0 0" size="0.03"/>
    </body>
    <body name="shoulder_pan" pos="0 -0.188 0">
      <joint name="shoulder_pan" axis="0 0 1" range="-2.2854 1.714602" damping="10"/>
      <geom type="sphere" pos="-0.06 0.05 0.2" size="0.05"/>
      <geom type="sphere" pos="0.06 0.05 0.2" size="0.05"/>
      <geom type="sphere" pos="-0.06 0.09 0.2" size="0.03"/>
      <geom type="sphere" pos="0.06 0.09 0.2" size="0.03"/>
      <geom type="capsule" fromto="0 0 -0.4 0 0 0.2" size="0.1"/>
      <body name="shoulder_lift" pos="0.1 0 0">
        <joint name="shoulder_lift" axis="0 1 0" range="-0.5236 1.3963" damping="10"/>
        <geom type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.1"/>
        <body name="upper_arm_roll" pos="0 0 0">
          <joint name="upper_arm_roll" axis="1 0 0" range="-3.9 0.8" damping="0.1"/>
          <geom type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.02"/>
          <geom name="upper_arm" type="capsule" fromto="0 0 0 0.4 0 0" size="0.06"/>
          <body name="elbow_flex" pos="0.4 0 0">
            <joint name="elbow_flex" axis="0 1 0" range="-2.3213 0" damping="1"/>
            <geom type="capsule" fromto="0 -0.02 0 0 0.02 0" size="0.06"/>
            <body name="forearm_roll" pos="0 0 0">
              <joint name="forearm_roll" axis="1 0 0" limited="false" damping="0.1"/>
              <geom type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.02"/>
              <geom name="forearm" type="capsule" fromto="0 0 0 0.321 0 0" size="0.05"/>
              <body name="wrist_flex" pos="0.321 0 0">
                <joint name="wrist_flex" axis="0 1 0" range="-2.094 0" damping="0.1"/>
                <geom type="capsule" fromto="0 -0.02 0 0 0.02 0" size="0.01"/>
                <body name="wrist_roll" pos="0 0 0">
                  <joint name="wrist_roll" axis="1 0 0" limited="false" damping="0.1"/>
                  <geom type="capsule" fromto="-0.02 0 0 0.02 0 0" size="0.01"/>
                  <geom name="palm" type="capsule" fromto="0.05 0 -0.02 0.05 0 0.02" size="0.05"/>
                  <geom type="capsule" fromto="0.07691 0.03 0 0.16828 0.03495 0" size="0.01"/>
                  <geom type="capsule" fromto="0.16828 0.03495 0 0.25965 0.03495 0" size="0.01"/>
                  <geom type="capsule" fromto="0.07691 -0.03 0 0.16828 -0.03495 0" size="0.01"/>
                  <geom type="capsule" fromto="0.16828 -0.03495 0 0.25965 -0.03495 0" size="0.01"/>
                  <!-- the tool frame; the peg lies along its z (a body of its own, so that
                       the peg-mass variant can scale the peg alone) -->
                  <body name="peg" pos="0.18 0 0">
                    <geom name="peg" type="cylinder" fromto="0 0 -0.15 0 0 0.15" size="0.028"
                          density="2000" contype="2" conaffinity="1" rgba="0.8 0.6 0.6 1"/>
                    <site name="peg_tip" pos="0 0 -0.15" size="0.02"/>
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
    <!-- the two mocap bodies' walls touch (within the margins) and can never move each other -->
    <exclude body1="sides" body2="hole"/>
  </contact>
  <actuator>
    <motor name="shoulder_pan" joint="shoulder_pan" gear="20" ctrlrange="-1 1"/>
    <motor name="shoulder_lift" joint="shoulder_lift" gear="10" ctrlrange="-1 1"/>
    <motor name="upper_arm_roll" joint="upper_arm_roll" gear="10" ctrlrange="-1 1"/>
    <motor name="elbow_flex" joint="elbow_flex" gear="10" ctrlrange="-1 1"/>
    <motor name="forearm_roll" joint="forearm_roll" gear="10" ctrlrange="-1 1"/>
    <motor name="wrist_flex" joint="wrist_flex" gear="10" ctrlrange="-1 1"/>
    <motor name="wrist_roll" joint="wrist_roll" gear="10" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
