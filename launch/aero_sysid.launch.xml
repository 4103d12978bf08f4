<?xml version="1.0"?>
<!-- The aero_sysid pipeline: sampler (state topics -> samples), trainer (samples -> model),
     estimator (state topics + model -> coefficients, derivatives). Every node reads the same
     parameter file: the vehicle block and one section per node. -->
<launch>
  <arg name="params_file" default="$(find-pkg-share aero_sysid)/config/rpv.yaml"
       description="ROS 2 parameter file with the vehicle block and the node sections"/>
  <arg name="use_sim_time" default="false"
       description="follow /clock (e.g. from a bag played with --clock)"/>
  <arg name="train" default="true"
       description="start the sampler and trainer; false: estimator only, from its model file"/>

  <node pkg="aero_sysid" exec="sampler" name="sampler" output="screen" if="$(var train)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>

  <node pkg="aero_sysid" exec="trainer" name="trainer" output="screen" if="$(var train)">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>

  <node pkg="aero_sysid" exec="estimator" name="estimator" output="screen">
    <param from="$(var params_file)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
  </node>
</launch>
