# scenarios/tracking_offset_free_mpc.yaml with the `bench` preset: the drive-train and balloon
# non-idealities of a brushless servo with a lead-screw syringe drive and a 100 Hz
# real-time target (values and sources in models_fmu/modelica/Motor.mo and Balloon.mo;
# not tuned to any table). The encoder reads the motor side of the spindle's play, the
# tracking error is that of the piston (role position).
name: bench_tracking_offset_free_mpc
duration: 30.0
seed: 1
roles:                      # what each channel means: every layer finds channels by role
  icp: Phantom.icp
  ecg: Phantom.ecg
  position: Motor.piston       # the piston, through the play
  velocity: Motor.velocity
  current: Motor.current
  balloon_volume: Balloon.volume
plant:
  communication_step: 0.001
  fmus:
    Motor:
      path: builtin:Motor
      parameters:               # preset bench
        F_stribeck: 0.6         # N, breakaway 1.3x the 2 N Coulomb force
        v_stribeck: 2.0         # mm/s
        tau_current: 0.00016    # s, current loop about 1 kHz
        backlash: 0.02          # mm, lead-screw nut play
        k_contact: 200.0        # N/mm, plunger rod, stopper and clamp
        d_contact: 0.06         # N.s/mm, damping ratio about 0.3
        q_encoder: 0.001        # mm, 2000 counts/turn on a 2 mm lead
        solver.step: 0.0001     # s: RK4 needs h < 2.78*tau_current
    Balloon:
      path: builtin:Balloon
      parameters:               # preset bench
        P_hyst: 0.5             # mmHg, latex P-V hysteresis half-width
        V_hyst: 0.02            # ml
        G_leak: 1.4e-6          # ml/(s.mmHg): 0.1 ml/h at 20 mmHg
    Phantom: {path: builtin:Phantom, parameters: {heart_rate: 60}}
  connections:
    - Balloon.load_force -> Motor.load_force
    - Motor.piston -> Balloon.position
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  noise:
    Motor.encoder: 0.002      # mm, encoder
    Phantom.ecg: 0.02         # mV
controller:
  type: offset_free_mpc
  period: 0.01
  measurements: [Motor.encoder, Phantom.ecg]
  timing:                     # preset bench: the real-time target
    delay_ticks: 0            # the target writes u_k as soon as its ~0.1 ms QP is solved, not at k+1
    jitter_s: 0.0             # a real-time target jitters by microseconds, below the 1 ms step
  # actuator: the current role
  options:
    model: ../motor_model_op.json  # about 0.63 mm: icpwb identify scenarios/identify.yaml --about 0.63 --structure spring
    horizon: 15
    disturbance: input          # B_d = B, C_d = 0 (docs/figures.md: robust where the output form is not)
    observer_poles: [0.1, 0.15, 0.2]
    periodic_memory: true       # d_hat of the last beat, indexed by time since trigger
    memory_lag: 2               # ticks the estimate trails the disturbance
    memory_gain: 0.5            # memory moves halfway to each new beat: filters noise
    # defaults: memory_on_change: reshape, undershoot_mm: 0.0, brake_lead_s: 0.006 (docs/scenarios.md)
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 0.5
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../../runs}
