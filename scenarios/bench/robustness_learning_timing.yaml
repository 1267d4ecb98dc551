# Robustness map, learning, timing: the 90 BPM GP-UCB learning run of the bench with one
# non-ideality at a time (the others ideal); the map's amplification row:
#   icpwb batch scenarios/bench/robustness_learning_timing.yaml --jobs 2 --out runs/robustness
name: robustness_learning_timing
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
        solver.step: 0.0001
    Balloon:
      path: builtin:Balloon
      parameters: {}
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
  dir: ../../runs/robustness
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
sweep:
  controller.type:
  - value: offset_free_mpc
    label: offset_free_mpc
  controller.timing:
  - value:
      delay_ticks: 0
      jitter_s: 0.002
    label: jitter=0.002
  - value:
      delay_ticks: 1
      jitter_s: 0.0
    label: delay=1
