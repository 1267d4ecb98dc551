# lambda's effect on the learnt pulse: modulation_90bpm with J's mean term read as the
# mean rise in % (energy: mean_rise, J / a0^2 = -(A - 2)^2 - lambda r^2), one learning
# run per lambda. `icpwb batch scenarios/lambda_tradeoff_90bpm.yaml`, then
# `python scripts/lambda_tradeoff.py runs/lambda_tradeoff_90bpm --out DIR` draws the trade-off
# curve (amplification against mean rise, one point per lambda; docs/figures.md).
name: lambda_tradeoff_90bpm
duration: 600.0           # s at most: the run ends when learning is done
seed: 1
roles:                      # what each channel means: every layer finds channels by role
  icp: Phantom.icp
  ecg: Phantom.ecg
  position: Motor.position
  velocity: Motor.velocity
  current: Motor.current
  balloon_volume: Balloon.volume
plant:
  communication_step: 0.001
  fmus:
    Motor: {path: builtin:Motor}
    Balloon: {path: builtin:Balloon}
    Phantom: {path: builtin:Phantom, parameters: {heart_rate: 90}}
  connections:
    - Balloon.load_force -> Motor.load_force
    - Motor.position -> Balloon.position
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  noise:
    Motor.position: 0.002     # mm, encoder
    Phantom.icp: 0.01         # mmHg, pressure sensor
    Phantom.ecg: 0.02         # mV
controller:
  type: offset_free_mpc
  period: 0.01
  # measurements [position, ecg] and actuator current: from the roles
  options:
    model: motor_model_op.json  # about 0.63 mm: icpwb identify scenarios/identify.yaml --about 0.63 --structure spring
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
  magnitude_mm: 1.0           # the learning layer sets delay and magnitude
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs/lambda_tradeoff_90bpm}
learning:
  learner: gp_ucb          # a name in the icpwb.learners registry (icpwb plugins lists them)
  iterations: 20
  random_points: 5
  beta: 2.0
  cost_lambda: 0.1          # swept below
  energy: mean_rise         # E = (a0 r)^2, r the mean rise [%] (icpwb.learning.cost)
  delay_s: [0.0, 0.2]
  magnitude_mm: [0.2, 1.25]
  periods: 5                # counted beats per iteration
  epsilon_mm: 0.01          # memory settled: max |d'_k - d_k| below this
  max_settle_periods: 30    # beats waited at most; then scored anyway, flagged
  baseline_periods: 5
  final_periods: 10
sweep:
  learning.cost_lambda: [0.0, 0.03, 0.1, 0.3, 1.0, 3.0]
  seed: [1, 2, 3, 4, 5]
