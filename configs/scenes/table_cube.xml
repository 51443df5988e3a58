<!-- An example scene for simulator:=mujoco (scene:=table_cube): a table in front of the
     default robot (wim) and a 4 cm cube on it that the arm can push. The robot is added at
     the world's origin. plem eval judges an episode a success when the body named by a
     numeric "success/<body>" is inside its box (x0 y0 z0 x1 y1 z1, metres, world frame):
     here, the cube pushed 10 cm along +x. For another robot, move the table within its
     reach. -->
<mujoco model="table_cube">
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".82 .82 .8" rgb2=".72 .72 .7"
             width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba=".62 .47 .32 1"/>
    <material name="red" rgba=".85 .15 .12 1"/>
  </asset>
  <custom>
    <numeric name="success/cube" data="0.60 -0.35 0.44 0.85 -0.05 0.60"/>
  </custom>
  <worldbody>
    <light name="sun" pos="0 0 4" dir="0 0 -1" directional="true"/>
    <light name="fill" pos="2 -2 3" dir="-1 1 -1.5" diffuse=".4 .4 .4"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid"/>
    <geom name="table_top" type="box" pos="0.55 -0.1 0.425" size="0.3 0.4 0.025"
          material="wood"/>
    <geom name="table_leg_1" type="box" pos="0.28 -0.47 0.2" size="0.02 0.02 0.2" material="wood"/>
    <geom name="table_leg_2" type="box" pos="0.82 -0.47 0.2" size="0.02 0.02 0.2" material="wood"/>
    <geom name="table_leg_3" type="box" pos="0.28 0.27 0.2" size="0.02 0.02 0.2" material="wood"/>
    <geom name="table_leg_4" type="box" pos="0.82 0.27 0.2" size="0.02 0.02 0.2" material="wood"/>
    <body name="cube" pos="0.5 -0.2 0.47">
      <freejoint name="cube"/>
      <geom name="cube" type="box" size="0.02 0.02 0.02" mass="0.1" material="red"/>
    </body>
  </worldbody>
</mujoco>
