model Phantom "Brain phantom: Marmarou CSF compartment (exponential pressure-volume law) with cardiac pulsation"
  // Marmarou (1978): pressure-dependent compliance C(P) = 1/(E*(P - P0)), i.e. an
  // exponential pressure-volume law, CSF formation I_f and absorption through the outflow
  // resistance R_out into the sagittal sinus at P_ss. The balloon and the arterial blood
  // add volume to the same compartment. Values are normal adult values: E = 0.11 /ml
  // (pressure-volume index ln(10)/E = 21 ml; Ursino and Lodi 1997 use 0.11 /ml),
  // R_out = 10 mmHg/(ml/min) (upper normal, Czosnyka et al.), I_f = 0.35 ml/min. The sinus
  // pressure sets the mean ICP, P_ref = P_ss + I_f*R_out = 15 mmHg, which is also the
  // pressure at the start (the CSF volume starts at equilibrium).
  extends Cardiac(V_pulse = 0.4165);
  parameter Real E(unit="1/ml") = 0.11 "Elastance coefficient of the exponential pressure-volume law";
  parameter Real P0(unit="mmHg") = 0.0 "Reference pressure of the pressure-volume law";
  parameter Real R_out(unit="mmHg.s/ml") = 600.0 "CSF outflow resistance (10 mmHg per ml/min)";
  parameter Real I_f(unit="ml/s") = 0.0058333 "CSF formation rate (0.35 ml/min)";
  parameter Real P_ss(unit="mmHg") = 11.5 "Sagittal sinus pressure";
  parameter Real P_ref(unit="mmHg") = P_ss + I_f * R_out "ICP at the reference volume (mean ICP at rest)";
  input Real balloon_volume(unit="ml", start=0.0) "Volume of the balloon in the ventricle";
  output Real icp(unit="mmHg") "Intracranial pressure";
  Real csf_volume(unit="ml", start=0.0) "CSF volume relative to the resting equilibrium";
equation
  icp = P0 + (P_ref - P0) * exp(E * (csf_volume + arterial_volume + balloon_volume));
  der(csf_volume) = I_f - (icp - P_ss) / R_out;
end Phantom;
