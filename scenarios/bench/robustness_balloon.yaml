# Robustness map, balloon: each non-ideality of the bench preset alone over a range
# (the others ideal), for PID, MPC and offset-free MPC, 10 s per run:
#   icpwb batch scenarios/bench/robustness_balloon.yaml --jobs 2 --out runs/robustness
#   python scripts/robustness_map.py runs/robustness
name: robustness_balloon
duration: 10.0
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
        solver.step: 0.0001
    Balloon:
      path: builtin:Balloon
      parameters: {}
    Phantom:
      path: builtin:Phantom
      parameters:
        heart_rate: 60
  connections:
  - Balloon.load_force -> Motor.load_force
  - Motor.piston -> Balloon.position
  - Phantom.icp -> Balloon.icp
  - Balloon.volume -> Phantom.balloon_volume
  noise:
    Motor.encoder: 0.002
    Phantom.ecg: 0.02
controller:
  type: offset_free_mpc
  period: 0.01
  measurements:
  - Motor.encoder
  - Phantom.ecg
  timing:
    delay_ticks: 0
    jitter_s: 0.0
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
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 0.5
  neg_magnitude_mm: 0.0
  down_s: 0.05
output:
  dir: ../../runs/robustness
sweep:
  controller:
  - value:
      type: pid
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing:
        delay_ticks: 0
        jitter_s: 0.0
      options:
        model: ../motor_model.json
    label: pid
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing:
        delay_ticks: 0
        jitter_s: 0.0
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing:
        delay_ticks: 0
        jitter_s: 0.0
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
    label: offset_free_mpc
  plant.fmus.Balloon.parameters:
  - value: {}
    label: ideal
  - value:
      P_hyst: 0.25
      V_hyst: 0.02
    label: hyst=0.25
  - value:
      P_hyst: 0.5
      V_hyst: 0.02
    label: hyst=0.5
  - value:
      P_hyst: 1.0
      V_hyst: 0.02
    label: hyst=1
  - value:
      P_hyst: 2.0
      V_hyst: 0.02
    label: hyst=2
  - value:
      G_leak: 1.4e-06
    label: leak=1.4e-06
  - value:
      G_leak: 1.4e-05
    label: leak=1.4e-05
  - value:
      G_leak: 0.00014
    label: leak=0.00014
