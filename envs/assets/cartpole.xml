<!-- CartpoleSwingup for mpqjax: a cart on a rail with an unactuated pole, written for MJX.
     Pole angle 0 = upright (the hinge rotates +z towards +x). No contacts, no joint limits and no
     other constraints: the dynamics are pure rigid-body, so MJX's Euler step matches C MuJoCo's
     to float precision. One control step = one physics step of 0.05 s (100 steps = 5 s). -->
<mujoco model="cartpole_swingup">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.05" integrator="Euler" iterations="1" ls_iterations="1">
    <flag contact="disable" constraint="disable" eulerdamp="disable"/>
  </option>
  <worldbody>
    <body name="cart">
      <joint name="slider" type="slide" axis="1 0 0"/>
      <geom name="cart" type="box" size="0.2 0.15 0.1" mass="1.0"/>
      <body name="pole">
        <joint name="hinge" type="hinge" axis="0 1 0"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 1" size="0.045" mass="0.1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="slide" joint="slider" gear="10" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
