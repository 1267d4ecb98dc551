# Robustness map, timing: one-tick computation delay and sampling jitter alone, for PID,
# MPC and offset-free MPC, 10 s per run (run names <controller>-<point>):
#   icpwb batch scenarios/bench/robustness_timing.yaml --jobs 2 --out runs/robustness
name: robustness_timing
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
      timing: &id001
        delay_ticks: 0
        jitter_s: 0.0
      options:
        model: ../motor_model.json
    label: pid-ideal
  - value:
      type: pid
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: &id002
        delay_ticks: 0
        jitter_s: 0.001
      options:
        model: ../motor_model.json
    label: pid-jitter=0.001
  - value:
      type: pid
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: &id003
        delay_ticks: 0
        jitter_s: 0.002
      options:
        model: ../motor_model.json
    label: pid-jitter=0.002
  - value:
      type: pid
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: &id004
        delay_ticks: 0
        jitter_s: 0.004
      options:
        model: ../motor_model.json
    label: pid-jitter=0.004
  - value:
      type: pid
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: &id005
        delay_ticks: 1
        jitter_s: 0.0
      options:
        model: ../motor_model.json
    label: pid-delay=1
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id001
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc-ideal
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id002
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc-jitter=0.001
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id003
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc-jitter=0.002
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id004
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc-jitter=0.004
  - value:
      type: mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id005
      options:
        model: ../motor_model_op_flat.json
        horizon: 15
    label: mpc-delay=1
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id001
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
    label: offset_free_mpc-ideal
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id002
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
    label: offset_free_mpc-jitter=0.001
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id003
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
    label: offset_free_mpc-jitter=0.002
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id004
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
    label: offset_free_mpc-jitter=0.004
  - value:
      type: offset_free_mpc
      period: 0.01
      measurements:
      - Motor.encoder
      - Phantom.ecg
      timing: *id005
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
    label: offset_free_mpc-delay=1
