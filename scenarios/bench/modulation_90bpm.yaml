# scenarios/modulation_90bpm.yaml with the `bench` preset (models_fmu/modelica/Motor.mo,
# Balloon.mo; the same values as scenarios/bench/tracking_*.yaml): Table III under bench.
name: bench_modulation_90bpm
duration: 600.0
seed: 1
roles:
  icp: Phantom.icp
  ecg: Phantom.ecg
  position: Motor.piston
  velocity: Motor.velocity
  current: Motor.current
  balloon_volume: Balloon.volume
plant:
  communication_step: 0.001
  fmus:
    Motor:
      path: builtin:Motor
      parameters:
        F_stribeck: 0.6
        v_stribeck: 2.0
        tau_current: 0.00016
        backlash: 0.02
        k_contact: 200.0
        d_contact: 0.06
        q_encoder: 0.001
        solver.step: 0.0001
    Balloon:
      path: builtin:Balloon
      parameters:
        P_hyst: 0.5
        V_hyst: 0.02
        G_leak: 1.4e-06
    Phantom:
      path: builtin:Phantom
      parameters:
        heart_rate: 90
  connections:
  - Balloon.load_force -> Motor.load_force
  - Motor.piston -> Balloon.position
  - Phantom.icp -> Balloon.icp
  - Balloon.volume -> Phantom.balloon_volume
  noise:
    Motor.encoder: 0.002
    Phantom.icp: 0.01
    Phantom.ecg: 0.02
controller:
  type: offset_free_mpc
  period: 0.01
  options:
    model: ../motor_model_op.json
    horizon: 15
    disturbance: input
    observer_poles:
    - 0.1
    - 0.15
    - 0.2
    periodic_memory: true
    memory_lag: 2
    memory_gain: 0.5
  measurements:
  - Motor.encoder
  - Phantom.ecg
  timing:
    delay_ticks: 0
    jitter_s: 0.0
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 1.0
  neg_magnitude_mm: 0.0
  down_s: 0.05
output:
  dir: ../../runs
learning:
  learner: gp_ucb
  iterations: 20
  random_points: 5
  beta: 2.0
  cost_lambda: 1.0
  energy: mean_shift
  delay_s:
  - 0.0
  - 0.2
  magnitude_mm:
  - 0.2
  - 1.25
  periods: 5
  epsilon_mm: 0.01
  max_settle_periods: 30
  baseline_periods: 5
  final_periods: 10
