<!-- The packing cell: the UR3e on a table, lit from above. sim/scene.py adds the tool, both
     cameras, the box and the products (their sizes and looks come from the product config). -->
<mujoco model="ihvs cell">
  <include file="ur3e.xml"/>

  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="3"/>

  <visual>
    <!-- No shadows, no multisampling: about 100x faster on the CPU renderer, and the
         cameras' images do not need them. Coarser tessellation of round geoms and flat box
         faces (directional light only) save another ~15 % of render time. -->
    <quality shadowsize="0" offsamples="0" numslices="16" numstacks="8" numquads="1"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0 0 0"/>
    <global offwidth="1280" offheight="720"/>
  </visual>

  <asset>
    <texture name="table" type="2d" builtin="checker" rgb1="0.56 0.57 0.58" rgb2="0.52 0.53 0.54" width="256" height="256"/>
    <material name="table" texture="table" texrepeat="8 8"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.1 0.3 1.2" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6" specular="0 0 0"/>
    <geom name="table" type="plane" size="1 1 0.01" material="table" condim="3" friction="0.8"/>
  </worldbody>

</mujoco>
