<!--
  MuJoCo peer of cwyc's rapier "tool-use" arena (crates/cwyc-env/src/arena.rs, preset
  `tool-use`), for bench/mujoco_env.py. Not the original CWYC scene (that one is 30x30,
  frictionless and teleports held objects; see docs/original.md sections 2-3).

  Top-down 2-D world in the z = 0 plane: gravity is off, there is no floor, every body moves
  on two slide joints (x, y) and cannot rotate. Units: m, kg, s, N.

  Ground friction of our rapier arena (Coulomb mu = 0.01, g = 9.81, on the agent and on free
  or held objects) is modelled as joint `frictionloss` = mu*m*g on each slide joint, and the
  viscous drag (rapier linear_damping c = 0.05 1/s, i.e. F = -c*m*v) as joint `damping`
  b = c*m (N*s/m):
      agent       m 2.618   frictionloss 0.256826   damping 0.1309
      tool        m 0.5     frictionloss 0.04905    damping 0.025
      heavy       m 3       frictionloss 0.2943     damping 0.15
      unreliable  m 0.5     frictionloss 0.04905    damping 0.025
      random      m 10      no ground friction      damping 0.5, stiffness 0.1 (spring to spawn)
  Body positions of the objects are their spawn points; bench/mujoco_env.py writes
  model.body_pos at every reset, so joint position 0 = spawn point (= the random box's anchor).

  Collision classes (contype = class bit, conaffinity = classes it collides with; symmetric,
  so MuJoCo's OR rule gives exactly rapier's group table):
      wall 1 -> {agent, object, held, random}         contype 1  conaffinity 30
      agent 2 -> {wall, object}                       contype 2  conaffinity 5
      object 4 -> {wall, agent, object, held}         contype 4  conaffinity 15
      held 8 -> {wall, object}                        contype 8  conaffinity 5
      random 16 -> {wall}                             contype 16 conaffinity 1
  A picked-up object is switched from class "object" to "held" at run time
  (model.geom_contype / geom_conaffinity).

  Possession = the weld equalities below (inactive at start, data.eq_active[i] = 1 on touch,
  relpose written at that moment). "Locked in place" (heavy until attached, an unresponsive
  unreliable box) = joint equalities pinning both slide joints at 0, the peer of rapier's
  lock_translations().

  integrator="RK4" is the original's; mujoco_env.py overrides model.opt.integrator for
  --integrator euler / implicitfast.
-->
<mujoco model="cwyc_arena_peer">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.01" integrator="RK4" gravity="0 0 0"/>

  <default>
    <geom friction="1 0.005 0.0001" condim="3" margin="0"/>
    <joint armature="0" limited="false"/>
  </default>

  <worldbody>
    <!-- walls: inner faces at +-10, thickness 0.5 -->
    <geom name="wall_n" type="box" pos="0 10.25 0" size="10.5 0.25 1" contype="1" conaffinity="30"/>
    <geom name="wall_s" type="box" pos="0 -10.25 0" size="10.5 0.25 1" contype="1" conaffinity="30"/>
    <geom name="wall_e" type="box" pos="10.25 0 0" size="0.25 10.5 1" contype="1" conaffinity="30"/>
    <geom name="wall_w" type="box" pos="-10.25 0 0" size="0.25 10.5 1" contype="1" conaffinity="30"/>

    <body name="agent" pos="0 0 0">
      <joint name="agent_x" type="slide" axis="1 0 0" damping="0.1309" frictionloss="0.256826"/>
      <joint name="agent_y" type="slide" axis="0 1 0" damping="0.1309" frictionloss="0.256826"/>
      <geom name="agent" type="sphere" size="0.5" mass="2.618" contype="2" conaffinity="5"/>
    </body>

    <body name="tool" pos="5 0 0">
      <joint name="tool_x" type="slide" axis="1 0 0" damping="0.025" frictionloss="0.04905"/>
      <joint name="tool_y" type="slide" axis="0 1 0" damping="0.025" frictionloss="0.04905"/>
      <geom name="tool" type="box" size="0.6 0.6 0.6" mass="0.5" contype="4" conaffinity="15"/>
    </body>

    <body name="heavy" pos="0 5 0">
      <joint name="heavy_x" type="slide" axis="1 0 0" damping="0.15" frictionloss="0.2943"/>
      <joint name="heavy_y" type="slide" axis="0 1 0" damping="0.15" frictionloss="0.2943"/>
      <geom name="heavy" type="box" size="0.6 0.6 0.6" mass="3" contype="4" conaffinity="15"/>
    </body>

    <body name="unreliable" pos="-5 0 0">
      <joint name="unreliable_x" type="slide" axis="1 0 0" damping="0.025" frictionloss="0.04905"/>
      <joint name="unreliable_y" type="slide" axis="0 1 0" damping="0.025" frictionloss="0.04905"/>
      <geom name="unreliable" type="box" size="0.6 0.6 0.6" mass="0.5" contype="4" conaffinity="15"/>
    </body>

    <body name="random" pos="0 -5 0">
      <joint name="random_x" type="slide" axis="1 0 0" damping="0.5" stiffness="0.1" springref="0"/>
      <joint name="random_y" type="slide" axis="0 1 0" damping="0.5" stiffness="0.1" springref="0"/>
      <geom name="random" type="box" size="0.6 0.6 0.6" mass="10" contype="16" conaffinity="1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="fx" joint="agent_x" gear="1" ctrlrange="-1 1"/>
    <motor name="fy" joint="agent_y" gear="1" ctrlrange="-1 1"/>
  </actuator>

  <equality>
    <!-- possession: agent (body1) holds the object (body2); relpose set when activated -->
    <weld name="hold_tool" body1="agent" body2="tool" active="false"/>
    <weld name="hold_heavy" body1="agent" body2="heavy" active="false"/>
    <weld name="hold_unreliable" body1="agent" body2="unreliable" active="false"/>
    <!-- locked in place: heavy until attached, unreliable when unresponsive -->
    <joint name="lock_heavy_x" joint1="heavy_x" polycoef="0 0 0 0 0" active="true"/>
    <joint name="lock_heavy_y" joint1="heavy_y" polycoef="0 0 0 0 0" active="true"/>
    <joint name="lock_unreliable_x" joint1="unreliable_x" polycoef="0 0 0 0 0" active="false"/>
    <joint name="lock_unreliable_y" joint1="unreliable_y" polycoef="0 0 0 0 0" active="false"/>
  </equality>
</mujoco>
