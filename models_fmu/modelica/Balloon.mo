model Balloon "Balloon catheter fed by the syringe through a compliant, resistive fluid line"
  // The piston displaces fluid only beyond the inflation onset x0 (below it the folded
  // balloon and the dead volume take up the stroke: no inflation below baseline). The
  // displaced fluid compresses the line (compliance C_line) and flows through the catheter
  // lumen (resistance R_line) into the balloon, whose latex membrane stiffens with volume
  // (exponential law, plus a wall term that diverges at the maximum volume V_max = 2.5 ml of
  // a Fogarty catheter). A collapsed balloon (volume < 0) resists with stiffness k_collapse.
  // Pressures are gauge pressures in mmHg; volumes in ml; 1 mmHg.mm2 = 133.322e-6 N.
  //
  // Non-idealities, off at the defaults (zero terms: the ideal traces stay bit-identical):
  //  - Pressure-volume hysteresis of the latex membrane: a Dahl-type state `hysteresis`
  //    added to the membrane pressure, der(h) = q/V_hyst*(P_hyst - h*tanh(q/q_hyst)) for
  //    the inflow q. Filling from h = 0 at a steady inflow gives h = P_hyst*(1 -
  //    exp(-dV/V_hyst)): the loop's two branches lie 2*P_hyst apart once dV >> V_hyst.
  //  - A slow leak from the syringe and line to the atmosphere, through a conductance
  //    G_leak: der(leaked) = G_leak*pressure, and the leaked fluid leaves the line.
  // The `bench` preset: P_hyst = 0.5 mmHg, V_hyst = 0.02 ml, from the mechanical
  // hysteresis of natural-rubber latex (a loading/unloading energy loss of a few per
  // cent at small strain, against the membrane's ~20 mmHg at the 0.3-0.4 ml operating
  // volume); G_leak = 1.4e-6 ml/(mmHg.s): 0.1 ml/h at 20 mmHg, a luer fitting or a
  // stopcock that passes a pressure-decay test but not a bubble test (ISO 80369-7
  // tests luer leakage with a pressure decay over seconds, which a 0.1 ml/h leak passes).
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
  parameter Real P_hyst(unit="mmHg") = 0.0 "Half-width of the membrane's pressure-volume hysteresis loop (0: off)";
  parameter Real V_hyst(unit="ml") = 0.02 "Volume over which the hysteresis pressure builds up after a reversal";
  parameter Real q_hyst(unit="ml/s") = 0.01 "Flow scale of the smoothed sign of the hysteresis";
  parameter Real G_leak(unit="ml.s-1/mmHg") = 0.0 "Conductance of a slow leak from the line (0: none)";
  input Real position(unit="mm", start=0.63) "Piston position from the motor";
  input Real icp(unit="mmHg", start=15.0) "Pressure around the balloon (ICP of the phantom)";
  output Real volume(unit="ml", start=0.0) "Balloon volume (fluid in the balloon)";
  output Real pressure(unit="mmHg") "Fluid pressure in the syringe and line, acting on the piston";
  output Real load_force(unit="N") "Force of the fluid on the piston";
  Real displaced(unit="ml") "Fluid volume displaced by the piston beyond the inflation onset";
  Real membrane(unit="mmHg") "Transmural pressure of the balloon membrane";
  Real inflow(unit="ml/s") "Flow from the line into the balloon";
  output Real hysteresis(unit="mmHg", start=0.0) "Hysteresis pressure of the membrane";
  output Real leaked(unit="ml", start=0.0) "Fluid lost through the leak";
equation
  displaced = area / 1000.0 * 0.5 * (position - x0 + sqrt((position - x0) ^ 2 + x_smooth ^ 2));
  membrane = if volume > 0 then P_e * (exp(volume / V_e) - 1.0) + P_w * volume / (V_max - volume)
             else k_collapse * volume;
  pressure = (displaced - volume - leaked) / C_line;
  inflow = (pressure - icp - membrane - hysteresis) / R_line;
  der(hysteresis) = inflow / V_hyst * (P_hyst - hysteresis * tanh(inflow / q_hyst));
  der(leaked) = G_leak * pressure;
  der(volume) = inflow;
  load_force = pressure * area * 133.322387415e-6;
end Balloon;
