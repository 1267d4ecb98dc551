model PhantomStiff "Stiff brain phantom: hyperbolic pressure-volume law, lower compliance, higher outflow resistance"
  // A phantom with little volume reserve: P = P0 + (P_ref - P0)*V_res/(V_res - dV), the
  // hyperbolic law of a compartment that can take at most V_res more volume (the
  // Langfitt-type curve). Its compliance at rest, V_res/(P_ref - P0) = 0.2 ml/mmHg, is
  // a third of Phantom's (0.61 ml/mmHg); the pulsatile volume is scaled down so that the
  // resting pulse amplitude is again about 1 mmHg. Same interface as Phantom.
  extends Cardiac(V_pulse = 0.1372);
  parameter Real V_res(unit="ml") = 3.0 "Volume reserve: the pressure diverges at this added volume";
  parameter Real P0(unit="mmHg") = 0.0 "Reference pressure of the pressure-volume law";
  parameter Real R_out(unit="mmHg.s/ml") = 900.0 "CSF outflow resistance (15 mmHg per ml/min)";
  parameter Real I_f(unit="ml/s") = 0.0058333 "CSF formation rate (0.35 ml/min)";
  parameter Real P_ss(unit="mmHg") = 9.75 "Sagittal sinus pressure";
  parameter Real P_ref(unit="mmHg") = P_ss + I_f * R_out "ICP at the reference volume (mean ICP at rest)";
  input Real balloon_volume(unit="ml", start=0.0) "Volume of the balloon in the ventricle";
  output Real icp(unit="mmHg") "Intracranial pressure";
  Real csf_volume(unit="ml", start=0.0) "CSF volume relative to the resting equilibrium";
equation
  icp = P0 + (P_ref - P0) * V_res / (V_res - (csf_volume + arterial_volume + balloon_volume));
  der(csf_volume) = I_f - (icp - P_ss) / R_out;
end PhantomStiff;
