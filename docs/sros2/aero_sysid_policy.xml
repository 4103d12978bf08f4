<?xml version="1.0" encoding="UTF-8"?>
<policy version="0.2.0" xmlns:xi="http://www.w3.org/2003/XInclude">
  <enclaves>
    <enclave path="/aero_sysid/sampler">
      <profiles>
        <profile ns="/" node="sampler">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW">
            <topic>imu</topic><topic>odom</topic><topic>controls</topic>
            <topic>air_velocity</topic><topic>thrust</topic>
            <topic>mass</topic><topic>static_temperature</topic><topic>static_pressure</topic>
          </topics>
          <topics publish="ALLOW"><topic>samples</topic><topic>diagnostics</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aero_sysid/trainer">
      <profiles>
        <profile ns="/" node="trainer">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW"><topic>samples</topic></topics>
          <topics publish="ALLOW"><topic>model</topic><topic>diagnostics</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aero_sysid/estimator">
      <profiles>
        <profile ns="/" node="estimator">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW">
            <topic>imu</topic><topic>odom</topic><topic>controls</topic>
            <topic>air_velocity</topic><topic>thrust</topic>
            <topic>mass</topic><topic>static_temperature</topic><topic>static_pressure</topic><topic>model</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>coefficients</topic><topic>derivatives</topic>
            <topic>coefficients_std</topic><topic>derivatives_std</topic>
            <topic>estimate_status</topic><topic>diagnostics</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aero_sysid/controller">
      <profiles>
        <profile ns="/" node="controller">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW">
            <topic>imu</topic><topic>odom</topic><topic>controls</topic>
            <topic>air_velocity</topic><topic>thrust</topic>
            <topic>mass</topic><topic>static_temperature</topic><topic>static_pressure</topic>
            <topic>derivatives</topic><topic>derivatives_std</topic><topic>estimate_status</topic>
          </topics>
          <topics publish="ALLOW"><topic>control_command</topic><topic>diagnostics</topic></topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/aero_sysid/lateral_controller">
      <profiles>
        <profile ns="/" node="lateral_controller">
          <xi:include href="common/node.xml" xpointer="xpointer(/profile/*)"/>
          <topics subscribe="ALLOW">
            <topic>imu</topic><topic>odom</topic><topic>controls</topic>
            <topic>air_velocity</topic><topic>thrust</topic>
            <topic>mass</topic><topic>static_temperature</topic><topic>static_pressure</topic>
            <topic>derivatives</topic><topic>derivatives_std</topic><topic>estimate_status</topic>
          </topics>
          <topics publish="ALLOW"><topic>lateral_command</topic><topic>diagnostics</topic></topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
