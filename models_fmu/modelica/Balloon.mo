model Balloon "Balloon catheter fed by the syringe through a compliant, resistive fluid line"
  // The piston displaces fluid only beyond the inflation onset x0 (below it the folded
  // balloon and the dead volume take up the stroke: no inflation below baseline). The
  // displaced fluid compresses the line (compliance C_line) and flows through the catheter
  // lumen (resistance R_line) into the balloon, whose latex membrane stiffens with volume
  // (exponential law, plus a wall term that diverges at the maximum volume V_max = 2.5 ml of
  // a Fogarty catheter). A collapsed balloon (volume < 0) resists with stiffness k_collapse.
  // Pressures are gauge pressures in mmHg; volumes in ml; 1 mmHg.mm2 = 133.322e-6 N.
  parameter Real x0(unit="mm") = 0.63 "Piston position at which balloon inflation begins";
  parameter Real x_smooth(unit="mm") = 0.02 "Width of the smooth onset of inflation around x0";
  parameter Real area(unit="mm2") = 700.0 "Piston area (30 mm syringe): 0.7 ml per mm of stroke";
  parameter Real C_line(unit="ml/mmHg") = 0.0015 "Compliance of syringe and fluid line (tubing, trapped air)";
  parameter Real R_line(unit="mmHg.s/ml") = 2.0 "Hydraulic resistance of the catheter lumen";
  parameter Real P_e(unit="mmHg") = 20.0 "Pressure scale of the exponential membrane law";
  parameter Real V_e(unit="ml") = 0.5 "Volume scale of the exponential membrane law";
  parameter Real P_w(unit="mmHg") = 10.0 "Pressure scale of the wall term near maximum volume";
  parameter Real V_max(unit="ml") = 2.5 "Maximum balloon volume (Fogarty catheter, 2.5 ml)";
  parameter Real k_collapse(unit="mmHg/ml") = 1000.0 "Stiffness of the collapsed balloon (volume < 0)";
  input Real position(unit="mm", start=0.63) "Piston position from the motor";
  input Real icp(unit="mmHg", start=15.0) "Pressure around the balloon (ICP of the phantom)";
  output Real volume(unit="ml", start=0.0) "Balloon volume (fluid in the balloon)";
  output Real pressure(unit="mmHg") "Fluid pressure in the syringe and line, acting on the piston";
  output Real load_force(unit="N") "Force of the fluid on the piston";
  Real displaced(unit="ml") "Fluid volume displaced by the piston beyond the inflation onset";
  Real membrane(unit="mmHg") "Transmural pressure of the balloon membrane";
  Real inflow(unit="ml/s") "Flow from the line into the balloon";
equation
  displaced = area / 1000.0 * 0.5 * (position - x0 + sqrt((position - x0) ^ 2 + x_smooth ^ 2));
  membrane = if volume > 0 then P_e * (exp(volume / V_e) - 1.0) + P_w * volume / (V_max - volume)
             else k_collapse * volume;
  pressure = (displaced - volume) / C_line;
  inflow = (pressure - icp - membrane) / R_line;
  der(volume) = inflow;
  load_force = pressure * area * 133.322387415e-6;
end Balloon;
