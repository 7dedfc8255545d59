<!--
  The paper's "tumblebot" (Fig. 1) as a planar MuJoCo model, in the x-z plane.

  Chassis: a 5 kg box, 0.5 m long and 0.2 m tall, free to slide in x and z and to pitch about y.
  Two legs, front and rear, each of two 0.5 kg capsule limbs: L1 hinged to the chassis (the hip motor),
  L2 hinged at L1's free end (the knee motor). Each limb is 0.3 m long, so a leg reaches 0.6 m: enough
  to hook over an obstacle about as tall as the chassis is long.

  Motors: velocity servos with the paper's rate range [-6, 6] rad/s and a finite torque limit (the
  paper's proposed mitigation for explosive motion). The armature stands for the motor's rotor and keeps
  the velocity servo stable under the semi-implicit Euler integrator at a 5 ms step.

  Friction: PyMunk multiplies the two surfaces' coefficients, so the paper's 20 on every surface gives
  an effective 400: a limb never slips. MuJoCo combines by maximum; 2.0 (the "traction" knob's
  default, set by mjx_imagine.world) is already far beyond what a limb pushing at up to ~60 degrees
  from the contact normal needs, while keeping the contact solver well conditioned.

  Robot geoms have contype=1 conaffinity=0 and terrain geoms contype=0 conaffinity=1, so the robot
  touches the terrain but never itself, and obstacles never collide with each other.
-->
<mujoco model="tumblebot">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" gravity="0 0 -9" integrator="Euler" cone="pyramidal"/>

  <default>
    <geom contype="1" conaffinity="0" condim="3" friction="2.0 0.005 0.0001" solref="0.01 1"/>
    <joint armature="0.02" damping="0.05"/>
    <default class="limb">
      <geom type="capsule" size="0.03" mass="0.5" rgba="0.2 0.45 0.85 1"/>
    </default>
  </default>

  <worldbody>
    <light pos="0 -3 4" dir="0 1 -1"/>
    <body name="chassis" pos="0 0 0.75">
      <joint name="root_x" type="slide" axis="1 0 0" armature="0" damping="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" armature="0" damping="0"/>
      <joint name="root_pitch" type="hinge" axis="0 1 0" armature="0" damping="0"/>
      <geom name="chassis" type="box" size="0.25 0.1 0.1" mass="5" rgba="0.85 0.3 0.2 1"/>

      <body name="front_L1" pos="0.2 0.13 0">
        <joint name="front_hip" type="hinge" axis="0 1 0"/>
        <geom name="front_L1" class="limb" fromto="0 0 0 0 0 -0.3"/>
        <body name="front_L2" pos="0 0 -0.3">
          <joint name="front_knee" type="hinge" axis="0 1 0"/>
          <geom name="front_L2" class="limb" fromto="0 0 0 0 0 -0.3" rgba="0.15 0.65 0.5 1"/>
        </body>
      </body>

      <body name="rear_L1" pos="-0.2 -0.13 0">
        <joint name="rear_hip" type="hinge" axis="0 1 0"/>
        <geom name="rear_L1" class="limb" fromto="0 0 0 0 0 -0.3"/>
        <body name="rear_L2" pos="0 0 -0.3">
          <joint name="rear_knee" type="hinge" axis="0 1 0"/>
          <geom name="rear_L2" class="limb" fromto="0 0 0 0 0 -0.3" rgba="0.15 0.65 0.5 1"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <velocity name="front_hip" joint="front_hip" kv="4" ctrlrange="-6 6" forcerange="-30 30"/>
    <velocity name="front_knee" joint="front_knee" kv="4" ctrlrange="-6 6" forcerange="-30 30"/>
    <velocity name="rear_hip" joint="rear_hip" kv="4" ctrlrange="-6 6" forcerange="-30 30"/>
    <velocity name="rear_knee" joint="rear_knee" kv="4" ctrlrange="-6 6" forcerange="-30 30"/>
  </actuator>
</mujoco>
