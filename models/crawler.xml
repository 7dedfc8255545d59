<!--
  The crawler: a second robot for mjx_imagine, unlike the tumblebot in shape and in motors.

  Chassis: a 4 kg box, 0.8 m long and 0.12 m tall, free to slide in x and z and to pitch about y (the
  robot contract, docs/robots.md). Three legs, front, middle and rear, each of two 0.3 kg capsule limbs
  (0.25 m, then 0.22 m): six velocity servos, the hips in [-6, 6] rad/s and the knees in [-5, 5] (the
  searches take each motor's rates from its ctrlrange), with a 25 N m force limit.

  Held for a second, a rate turns a limb by up to 6 rad, so a leg wheels about its hip; with three
  of them under a long, low chassis the crawler rolls over low obstacles rather than tumbling over
  them as the tumblebot does.

  Robot geoms have contype=1 conaffinity=0, as the tumblebot's: the robot touches the terrain but
  never itself.
-->
<mujoco model="crawler">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" gravity="0 0 -9" integrator="Euler" cone="pyramidal"/>
  <default>
    <geom contype="1" conaffinity="0" condim="3" friction="2.0 0.005 0.0001" solref="0.01 1"/>
    <joint armature="0.02" damping="0.05"/>
    <default class="limb">
      <geom type="capsule" size="0.03" mass="0.3" rgba="0.2 0.45 0.85 1"/>
    </default>
  </default>
  <worldbody>
    <body name="chassis" pos="0 0 0.55">
      <joint name="root_x" type="slide" axis="1 0 0" armature="0" damping="0"/>
      <joint name="root_z" type="slide" axis="0 0 1" armature="0" damping="0"/>
      <joint name="root_pitch" type="hinge" axis="0 1 0" armature="0" damping="0"/>
      <geom name="chassis" type="box" size="0.4 0.08 0.06" mass="4" rgba="0.55 0.35 0.7 1"/>
      <body name="front_L1" pos="0.35 0.13 0">
        <joint name="front_hip" type="hinge" axis="0 1 0"/>
        <geom name="front_L1" class="limb" fromto="0 0 0 0 0 -0.25"/>
        <body name="front_L2" pos="0 0 -0.25">
          <joint name="front_knee" type="hinge" axis="0 1 0"/>
          <geom name="front_L2" class="limb" fromto="0 0 0 0 0 -0.22" rgba="0.15 0.65 0.5 1"/>
        </body>
      </body>
      <body name="middle_L1" pos="0 -0.13 0">
        <joint name="middle_hip" type="hinge" axis="0 1 0"/>
        <geom name="middle_L1" class="limb" fromto="0 0 0 0 0 -0.25"/>
        <body name="middle_L2" pos="0 0 -0.25">
          <joint name="middle_knee" type="hinge" axis="0 1 0"/>
          <geom name="middle_L2" class="limb" fromto="0 0 0 0 0 -0.22" rgba="0.15 0.65 0.5 1"/>
        </body>
      </body>
      <body name="rear_L1" pos="-0.35 0.13 0">
        <joint name="rear_hip" type="hinge" axis="0 1 0"/>
        <geom name="rear_L1" class="limb" fromto="0 0 0 0 0 -0.25"/>
        <body name="rear_L2" pos="0 0 -0.25">
          <joint name="rear_knee" type="hinge" axis="0 1 0"/>
          <geom name="rear_L2" class="limb" fromto="0 0 0 0 0 -0.22" rgba="0.15 0.65 0.5 1"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <velocity name="front_hip" joint="front_hip" kv="3" ctrlrange="-6 6" forcerange="-25 25"/>
    <velocity name="front_knee" joint="front_knee" kv="3" ctrlrange="-5 5" forcerange="-25 25"/>
    <velocity name="middle_hip" joint="middle_hip" kv="3" ctrlrange="-6 6" forcerange="-25 25"/>
    <velocity name="middle_knee" joint="middle_knee" kv="3" ctrlrange="-5 5" forcerange="-25 25"/>
    <velocity name="rear_hip" joint="rear_hip" kv="3" ctrlrange="-6 6" forcerange="-25 25"/>
    <velocity name="rear_knee" joint="rear_knee" kv="3" ctrlrange="-5 5" forcerange="-25 25"/>
  </actuator>
</mujoco>
