<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout for a running cd_control machine (root namespace; for /pm1 prefix
     every topic with /pm1). Load with: plotjuggler -l config/plotjuggler/cd_control_layout.xml
     It subscribes to the scalar topics only (long arrays such as profile stay out).
     Status fields come from /diagnostics, which PlotJuggler's ROS 2 plugin flattens into
     one series per key-value of each DiagnosticStatus. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="CD performance" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.34;0.33;0.33">
     <DockArea name="profile 2-sigma [lbs]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/profile_2sigma/data" color="#1f77b4"/>
       <curve name="/monitor/scan_2sigma/data" color="#aec7e8"/>
       <curve name="/monitor/cd_2sigma/data" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="variance split MD / CD / residual [lbs^2]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/monitor/md_variance/data" color="#ff7f0e"/>
       <curve name="/monitor/cd_variance/data" color="#1f77b4"/>
       <curve name="/monitor/residual_variance/data" color="#7f7f7f"/>
      </plot>
     </DockArea>
     <DockArea name="spectrum split at the controllable cut-off [lbs^2]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/monitor/controllable_power/data" color="#2ca02c"/>
       <curve name="/monitor/uncontrollable_power/data" color="#d62728"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Alarms and actuators" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.34;0.33;0.33">
     <DockArea name="CUSUM of the 2-sigma [lbs] and its alarm [0/1]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/monitor/cusum/data" color="#9467bd"/>
       <curve name="/monitor/cusum_alarm/data" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="picketing index [-] and model mismatch [-]">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/monitor/picketing_index/data" color="#ff7f0e"/>
       <curve name="/monitor/model_mismatch/data" color="#8c564b"/>
      </plot>
     </DockArea>
     <DockArea name="controller status: saturated zones, rejected inputs, mu_rs">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/diagnostics/svd_controller: control loop/saturated" color="#d62728"/>
       <curve name="/diagnostics/svd_controller: control loop/rejected_profiles" color="#7f7f7f"/>
       <curve name="/diagnostics/svd_controller: control loop/mu_rs" color="#1f77b4"/>
       <curve name="/diagnostics/plant_sim: simulation/rejected_setpoints" color="#bcbd22"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataStreamer ROS2 Topic Subscriber">
   <use_header_stamp value="false"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <selected_topics>
    <topic name="/profile_2sigma"/>
    <topic name="/monitor/scan_2sigma"/>
    <topic name="/monitor/cd_2sigma"/>
    <topic name="/monitor/md_variance"/>
    <topic name="/monitor/cd_variance"/>
    <topic name="/monitor/residual_variance"/>
    <topic name="/monitor/controllable_power"/>
    <topic name="/monitor/uncontrollable_power"/>
    <topic name="/monitor/cusum"/>
    <topic name="/monitor/cusum_alarm"/>
    <topic name="/monitor/picketing_index"/>
    <topic name="/monitor/model_mismatch"/>
    <topic name="/diagnostics"/>
   </selected_topics>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
