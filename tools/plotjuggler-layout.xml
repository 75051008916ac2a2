<?xml version='1.0' encoding='UTF-8'?>
<!-- dualv: the paper's figures for a dualv recording (telemetry.mcap) in PlotJuggler.
     File > Load data (telemetry.mcap), then File > Load layout (this file).
     Curve names are <topic>/<field>, as PlotJuggler's JSON parser names them. -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="dualv">
   <Container>
   <DockSplitter orientation="|" sizes="0.55;0.45" count="2">
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="Cartesian errors (m), Figs. 4/7">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="/dualv/pose/exy_m" color="#1f77b4"/>
       <curve name="/dualv/pose/ex_m" color="#d62728"/>
       <curve name="/dualv/pose/ey_m" color="#1ac938"/>
      </plot>
     </DockArea>
     <DockArea name="Orientation error (rad), Figs. 4/7">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="/dualv/pose/etheta_rad" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="Joint torques (N m), Figs. 5/8">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="/dualv/joints/tau1_nm" color="#1f77b4"/>
       <curve name="/dualv/joints/tau2_nm" color="#d62728"/>
       <curve name="/dualv/joints/tau3_nm" color="#1ac938"/>
       <curve name="/dualv/joints/tau4_nm" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
    <DockSplitter orientation="-" sizes="0.333333;0.333333;0.333333" count="3">
     <DockArea name="Path in the plane (m)">
      <plot mode="XYPlot" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="measured" curve_x="/dualv/pose/x_m" curve_y="/dualv/pose/y_m" color="#1f77b4"/>
       <curve name="desired" curve_x="/dualv/pose/xd_m" curve_y="/dualv/pose/yd_m" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="m_tp estimate (kg), Figs. 6/9">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="/dualv/estimates/m_tp_hat_kg" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="I_tp estimate (kg m^2), Figs. 6/9">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" bottom="0" top="1"/>
       <limitY/>
       <curve name="/dualv/estimates/i_tp_hat_kgm2" color="#1f77b4"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="DataLoad MCAP"/>
 </Plugins>
 <previouslyLoaded_Datafiles/>
</root>
