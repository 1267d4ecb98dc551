# The paper's waveform modulation experiment at 90 BPM configured to the letter of the
# paper (Sections II-IV): the output disturbance model (B_d = 0, C_d = 1), the disturbance
# memory replaced by each beat's estimates (d_hat <- d_hat'), no reshaping of the memory
# at a new pulse and no floor under the plan, and the cost J = -(p_amp - p_amp_ref)^2 -
# lambda sum_i p_i^2 as written. Only a divergence guard is added: beyond guard_mm of
# tracking error the memory is dropped (counted: summary controller.guard_trips).
# See docs/figures.md (Learning) for how it learns and how it differs from modulation_90bpm.
name: modulation_90bpm_paper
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
    disturbance: output         # the paper's B_d = 0, C_d = 1
    observer_poles: [0.4, 0.45, 0.5]
    periodic_memory: true
    memory_lag: 1
    memory_gain: 1.0            # the memory is replaced every beat
    memory_on_change: keep      # and used as it is after a change of theta
    undershoot_mm: null         # no floor under the plan: only the position limit
    brake_lead_s: 0.0
    guard_mm: 0.3               # divergence guard (not in the paper)
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 1.0           # the learning layer sets delay and magnitude
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs}
learning:
  learner: gp_ucb          # a name in the icpwb.learners registry (icpwb plugins lists them)
  iterations: 20
  random_points: 5
  beta: 2.0
  cost_lambda: 1.0
  energy: sum               # E = sum_i p_i^2, the formula as written
  delay_s: [0.0, 0.2]
  magnitude_mm: [0.2, 1.25]
  periods: 5                # counted beats per iteration
  epsilon_mm: 0.01          # memory settled: max |d'_k - d_k| below this
  max_settle_periods: 30    # beats waited at most; then scored anyway, flagged
  baseline_periods: 5
  final_periods: 10
  rest_periods: 0           # no rest between iterations: the paper's loop
