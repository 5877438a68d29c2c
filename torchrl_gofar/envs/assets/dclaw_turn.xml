<!--
  D'ClawTurn re-creation for torchrl_gofar, built from geometric primitives only.

  This is NOT the ROBEL asset: no meshes, and every dimension, mass and gain
  below was chosen for this package (see docs/environments/dclaw.md).

  Frames and units: metres, radians, z up. The valve turns about the world z
  axis through the origin; its angle is 0 when the marked (red) prong points
  along +x. The three fingers hang from a plate at angles pi/3, pi, 5pi/3 (so
  at valve angle 0 each finger sits midway between two prongs). Each finger
  body frame has x pointing radially outward, y tangential (counter-clockwise)
  and z up:
    abd  (hinge about the radial x axis; + moves the fingertip counter-clockwise)
    prox (hinge about the tangential y axis; + curls the finger inward)
    dist (hinge about the tangential y axis; + curls the finger inward)
  Joint ranges follow the real D'Claw's documented servo limits:
  abd [-pi/4, pi/4], prox [-pi/3, pi/3], dist [-pi/2, pi/2].

  Collision groups: claw geoms contype=2 conaffinity=1, valve and floor
  contype=1 conaffinity=2, so fingers touch the valve and the floor but not
  one another, and the valve does not touch the floor or its post.
-->
<mujoco model="dclaw_turn_primitives">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.0025" integrator="implicitfast"/>

  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>

  <default>
    <geom contype="2" conaffinity="1" friction="1 0.005 0.0001" solref="0.005 1"/>
    <joint damping="0.2" armature="0.005"/>
    <position kp="5" forcerange="-3 3"/>
    <default class="claw_visual">
      <geom contype="0" conaffinity="0" group="1" mass="0"/>
    </default>
    <default class="valve">
      <geom contype="1" conaffinity="2" rgba="0.75 0.75 0.8 1"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256"
             rgb1="0.25 0.26 0.28" rgb2="0.32 0.33 0.35"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light pos="0 0 1.0" dir="0 0 -1" directional="true"/>
    <light pos="0.5 -0.5 0.8" dir="-0.5 0.5 -0.8" directional="true" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <camera name="fixed" pos="0.38 -0.38 0.49" xyaxes="0.707 0.707 0 -0.45 0.45 0.77"/>
    <geom name="floor" type="plane" size="0.3 0.3 0.01" material="grid" contype="1" conaffinity="2"/>

    <!-- The claw: a top plate with three 3-joint fingers hanging from it. -->
    <body name="claw_mount" pos="0 0 0">
      <geom name="claw_plate" class="claw_visual" type="cylinder" pos="0 0 0.255" size="0.085 0.008"
            rgba="0.3 0.3 0.32 1"/>

      <!-- finger 0 at pi/3 -->
      <body name="f0_base" pos="0.025 0.0433013 0.22" euler="0 0 1.0471976">
        <geom class="claw_visual" type="box" pos="0 0 0.014" size="0.017 0.014 0.02" rgba="0.1 0.1 0.1 1"/>
        <body name="f0_abd_link">
          <joint name="f0_abd" axis="1 0 0" range="-0.7853982 0.7853982"/>
          <geom name="f0_bracket" class="claw_visual" type="box" pos="0 0 -0.015" size="0.006 0.016 0.015" mass="0.02"
                rgba="0.7 0.7 0.72 1"/>
          <body name="f0_prox_link" pos="0 0 -0.03">
            <joint name="f0_prox" axis="0 1 0" range="-1.0471976 1.0471976"/>
            <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
            <geom name="f0_prox_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.058" size="0.009"
                  mass="0.08" rgba="0.7 0.7 0.72 1"/>
            <body name="f0_dist_link" pos="0 0 -0.07">
              <joint name="f0_dist" axis="0 1 0" range="-1.5707963 1.5707963"/>
              <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
              <geom name="f0_dist_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.07" size="0.008"
                    mass="0.06" rgba="0.7 0.7 0.72 1"/>
              <geom name="f0_tip" type="sphere" pos="0 0 -0.08" size="0.009" mass="0.005"
                    rgba="0.2 0.35 0.8 1"/>
              <site name="f0_tip" pos="0 0 -0.08" size="0.002"/>
            </body>
          </body>
        </body>
      </body>

      <!-- finger 1 at pi -->
      <body name="f1_base" pos="-0.05 0 0.22" euler="0 0 3.1415927">
        <geom class="claw_visual" type="box" pos="0 0 0.014" size="0.017 0.014 0.02" rgba="0.1 0.1 0.1 1"/>
        <body name="f1_abd_link">
          <joint name="f1_abd" axis="1 0 0" range="-0.7853982 0.7853982"/>
          <geom name="f1_bracket" class="claw_visual" type="box" pos="0 0 -0.015" size="0.006 0.016 0.015" mass="0.02"
                rgba="0.7 0.7 0.72 1"/>
          <body name="f1_prox_link" pos="0 0 -0.03">
            <joint name="f1_prox" axis="0 1 0" range="-1.0471976 1.0471976"/>
            <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
            <geom name="f1_prox_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.058" size="0.009"
                  mass="0.08" rgba="0.7 0.7 0.72 1"/>
            <body name="f1_dist_link" pos="0 0 -0.07">
              <joint name="f1_dist" axis="0 1 0" range="-1.5707963 1.5707963"/>
              <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
              <geom name="f1_dist_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.07" size="0.008"
                    mass="0.06" rgba="0.7 0.7 0.72 1"/>
              <geom name="f1_tip" type="sphere" pos="0 0 -0.08" size="0.009" mass="0.005"
                    rgba="0.2 0.35 0.8 1"/>
              <site name="f1_tip" pos="0 0 -0.08" size="0.002"/>
            </body>
          </body>
        </body>
      </body>

      <!-- finger 2 at 5pi/3 -->
      <body name="f2_base" pos="0.025 -0.0433013 0.22" euler="0 0 5.2359878">
        <geom class="claw_visual" type="box" pos="0 0 0.014" size="0.017 0.014 0.02" rgba="0.1 0.1 0.1 1"/>
        <body name="f2_abd_link">
          <joint name="f2_abd" axis="1 0 0" range="-0.7853982 0.7853982"/>
          <geom name="f2_bracket" class="claw_visual" type="box" pos="0 0 -0.015" size="0.006 0.016 0.015" mass="0.02"
                rgba="0.7 0.7 0.72 1"/>
          <body name="f2_prox_link" pos="0 0 -0.03">
            <joint name="f2_prox" axis="0 1 0" range="-1.0471976 1.0471976"/>
            <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
            <geom name="f2_prox_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.058" size="0.009"
                  mass="0.08" rgba="0.7 0.7 0.72 1"/>
            <body name="f2_dist_link" pos="0 0 -0.07">
              <joint name="f2_dist" axis="0 1 0" range="-1.5707963 1.5707963"/>
              <geom class="claw_visual" type="box" size="0.014 0.017 0.014" rgba="0.1 0.1 0.1 1"/>
              <geom name="f2_dist_geom" type="capsule" fromto="0 0 -0.012 0 0 -0.07" size="0.008"
                    mass="0.06" rgba="0.7 0.7 0.72 1"/>
              <geom name="f2_tip" type="sphere" pos="0 0 -0.08" size="0.009" mass="0.005"
                    rgba="0.2 0.35 0.8 1"/>
              <site name="f2_tip" pos="0 0 -0.08" size="0.002"/>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!-- Static valve post. -->
    <geom name="valve_post" class="valve" type="cylinder" pos="0 0 0.0265" size="0.012 0.0265"
          contype="0" conaffinity="0" rgba="0.4 0.4 0.45 1"/>

    <!-- The valve: a hub with three radial prongs at height 0.06 m, prong 0 marked red. -->
    <body name="valve" pos="0 0 0.06">
      <joint name="valve_hinge" type="hinge" axis="0 0 1" damping="0.1" armature="0.0005"
             frictionloss="0.01"/>
      <geom name="valve_hub" class="valve" type="cylinder" size="0.018 0.007" mass="0.02"/>
      <geom name="prong0" class="valve" type="capsule" fromto="0.012 0 0 0.075 0 0" size="0.007"
            mass="0.01" rgba="0.85 0.15 0.15 1"/>
      <geom name="prong1" class="valve" type="capsule"
            fromto="-0.006 0.0103923 0 -0.0375 0.0649519 0" size="0.007" mass="0.01"/>
      <geom name="prong2" class="valve" type="capsule"
            fromto="-0.006 -0.0103923 0 -0.0375 -0.0649519 0" size="0.007" mass="0.01"/>
      <geom name="prong0_marker" type="sphere" pos="0.075 0 0.009" size="0.006"
            contype="0" conaffinity="0" mass="0" rgba="1 0.9 0.1 1"/>
    </body>

    <!-- Goal marker (visual only, moved by the env at reset). -->
    <body name="target" mocap="true" pos="0 0 0.002">
      <geom name="target_marker" type="capsule" fromto="0.085 0 0 0.12 0 0" size="0.005"
            contype="0" conaffinity="0" rgba="0.1 0.85 0.2 1"/>
    </body>

  </worldbody>

  <actuator>
    <position name="f0_abd" joint="f0_abd" ctrlrange="-0.7853982 0.7853982"/>
    <position name="f0_prox" joint="f0_prox" ctrlrange="-1.0471976 1.0471976"/>
    <position name="f0_dist" joint="f0_dist" ctrlrange="-1.5707963 1.5707963"/>
    <position name="f1_abd" joint="f1_abd" ctrlrange="-0.7853982 0.7853982"/>
    <position name="f1_prox" joint="f1_prox" ctrlrange="-1.0471976 1.0471976"/>
    <position name="f1_dist" joint="f1_dist" ctrlrange="-1.5707963 1.5707963"/>
    <position name="f2_abd" joint="f2_abd" ctrlrange="-0.7853982 0.7853982"/>
    <position name="f2_prox" joint="f2_prox" ctrlrange="-1.0471976 1.0471976"/>
    <position name="f2_dist" joint="f2_dist" ctrlrange="-1.5707963 1.5707963"/>
  </actuator>
</mujoco>
