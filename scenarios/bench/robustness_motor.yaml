# Robustness map, motor: each non-ideality of the bench preset alone over a range
# (the others ideal), for PID, MPC and offset-free MPC, 10 s per run:
#   icpwb batch scenarios/bench/robustness_motor.yaml --jobs 2 --out runs/robustness
#   python scripts/robustness_map.py runs/robustness
name: robustness_motor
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
  plant.fmus.Motor.parameters:
  - value:
      solver.step: 0.0001
    label: ideal
  - value:
      solver.step: 0.0001
      F_stribeck: 0.3
      v_stribeck: 2.0
    label: stribeck=0.3
  - value:
      solver.step: 0.0001
      F_stribeck: 0.6
      v_stribeck: 2.0
    label: stribeck=0.6
  - value:
      solver.step: 0.0001
      F_stribeck: 1.2
      v_stribeck: 2.0
    label: stribeck=1.2
  - value:
      solver.step: 0.0001
      F_stribeck: 2.4
      v_stribeck: 2.0
    label: stribeck=2.4
  - value:
      solver.step: 0.0001
      tau_current: 0.00016
    label: lag=0.00016
  - value:
      solver.step: 0.0001
      tau_current: 0.0005
    label: lag=0.0005
  - value:
      solver.step: 0.0001
      tau_current: 0.001
    label: lag=0.001
  - value:
      solver.step: 0.0001
      tau_current: 0.002
    label: lag=0.002
  - value:
      solver.step: 0.0001
      backlash: 0.01
      k_contact: 200.0
      d_contact: 0.06
    label: backlash=0.01
  - value:
      solver.step: 0.0001
      backlash: 0.02
      k_contact: 200.0
      d_contact: 0.06
    label: backlash=0.02
  - value:
      solver.step: 0.0001
      backlash: 0.05
      k_contact: 200.0
      d_contact: 0.06
    label: backlash=0.05
  - value:
      solver.step: 0.0001
      backlash: 0.1
      k_contact: 200.0
      d_contact: 0.06
    label: backlash=0.1
  - value:
      solver.step: 0.0001
      q_encoder: 0.001
    label: encoder=0.001
  - value:
      solver.step: 0.0001
      q_encoder: 0.005
    label: encoder=0.005
  - value:
      solver.step: 0.0001
      q_encoder: 0.01
    label: encoder=0.01
  - value:
      solver.step: 0.0001
      q_encoder: 0.02
    label: encoder=0.02
