partial model Cardiac "Cardiac drive shared by the brain phantoms: synthetic ECG and pulsatile arterial blood volume"
  // The beat phase is a continuous function of time, so no events are needed: beat k has
  // its R peak at t = t_first + k*60/heart_rate. Every wave (ECG P, Q, R, S, T and the
  // arterial volume waves P1, P2, P3) is a von Mises bump on that phase,
  //   bump(c, w) = exp((cos(omega*(time - t_first - c)) - 1)/(omega*w)^2),
  // centred c seconds after the R peak with a width of about w seconds; it is periodic
  // and as smooth as a Gaussian. Wave timings follow the usual ECG intervals (QRS about
  // 80 ms, T wave QT-scaled by Bazett's sqrt(RR)) and the ICP pulse morphology (percussion
  // wave P1 about 150-200 ms after the R peak, then tidal P2 and dicrotic P3).
  // The arterial volume has zero mean over a beat: each bump's mean over a period,
  // exp(-k)*I0(k) with k = 1/(omega*w)^2, is subtracted using the asymptotic series
  // 1/sqrt(2*pi*k)*(1 + 1/(8k) + 9/(128k^2)) (error < 1e-3 of the bump for k > 3).
  constant Real pi = 3.141592653589793;
  parameter Real heart_rate(unit="1/min") = 60.0 "Heart rate";
  parameter Real t_first(unit="s") = 0.3 "Time of the first R peak";
  parameter Real V_pulse(unit="ml") = 1.0 "Scale of the pulsatile arterial blood volume";
  parameter Real c1(unit="s") = 0.17 "Delay of the percussion wave P1 after the R peak";
  parameter Real w1(unit="s") = 0.045 "Width of P1";
  parameter Real a1(unit="1") = 1.0 "Relative volume of P1";
  parameter Real c2(unit="s") = 0.27 "Delay of the tidal wave P2 after the R peak";
  parameter Real w2(unit="s") = 0.055 "Width of P2";
  parameter Real a2(unit="1") = 0.75 "Relative volume of P2";
  parameter Real c3(unit="s") = 0.42 "Delay of the dicrotic wave P3 after the R peak";
  parameter Real w3(unit="s") = 0.05 "Width of P3";
  parameter Real a3(unit="1") = 0.35 "Relative volume of P3";
  parameter Real ecg_gain(unit="mV") = 1.0 "R-wave amplitude of the synthetic ECG";
  output Real ecg(unit="mV") "Synthetic ECG; its QRS complexes mark the beats";
  Real arterial_volume(unit="ml") "Pulsatile arterial blood volume (zero mean over a beat)";
  Real omega(unit="rad/s") "Angular beat frequency";
  Real phase(unit="rad") "Beat phase, 0 at each R peak (not wrapped)";
  Real rr(unit="s") "Beat period";
equation
  omega = 2.0 * pi * heart_rate / 60.0;
  rr = 60.0 / heart_rate;
  phase = omega * (time - t_first);
  ecg = ecg_gain * (0.12 * exp((cos(phase + omega * 0.16) - 1.0) / (omega * 0.025) ^ 2)
        - 0.12 * exp((cos(phase + omega * 0.03) - 1.0) / (omega * 0.010) ^ 2)
        + 1.00 * exp((cos(phase) - 1.0) / (omega * 0.012) ^ 2)
        - 0.25 * exp((cos(phase - omega * 0.03) - 1.0) / (omega * 0.010) ^ 2)
        + 0.30 * exp((cos(phase - omega * 0.28 * sqrt(rr)) - 1.0) / (omega * 0.05 * sqrt(rr)) ^ 2));
  arterial_volume = V_pulse * (
      a1 * (exp((cos(phase - omega * c1) - 1.0) / (omega * w1) ^ 2)
            - omega * w1 / sqrt(2.0 * pi) * (1.0 + (omega * w1) ^ 2 / 8.0 + 9.0 * (omega * w1) ^ 4 / 128.0))
    + a2 * (exp((cos(phase - omega * c2) - 1.0) / (omega * w2) ^ 2)
            - omega * w2 / sqrt(2.0 * pi) * (1.0 + (omega * w2) ^ 2 / 8.0 + 9.0 * (omega * w2) ^ 4 / 128.0))
    + a3 * (exp((cos(phase - omega * c3) - 1.0) / (omega * w3) ^ 2)
            - omega * w3 / sqrt(2.0 * pi) * (1.0 + (omega * w3) ^ 2 / 8.0 + 9.0 * (omega * w3) ^ 4 / 128.0)));
end Cardiac;
