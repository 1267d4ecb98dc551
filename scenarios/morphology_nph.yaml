# Learning the waveform's shape: on the physiological phantom's normal-pressure
# hydrocephalus preset (PhantomPhysio, as scenarios/phantom_nph.yaml, 60 BPM) the resting
# ICP is P2-dominant (P2/P1 about 1.26, the low-compliance pattern). GP-UCB shapes the
# balloon pulse so that the actuated waveform looks compliant, P2/P1 = 1.0, while the mean
# ICP rises at most 1.5 % against the rest before the final run, in at most 40 iterations.
# The pulse adds volume under the percussion wave P1 (about 0.25 s after the R peak), which
# raises P1 towards P2 (docs/morphology.md: the hand-picked pulses that show the direction).
name: morphology_nph
duration: 1500.0          # s at most: the run ends when learning is done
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
    Phantom:
      path: builtin:PhantomPhysio
      parameters:                 # preset nph (scenarios/phantom_nph.yaml)
        heart_rate: 60
        E: 0.30                   # 1/ml, PVI = ln(10)/E = 7.7 ml
        R_out: 1080.0             # mmHg.s/ml = 18 mmHg/(ml/min)
        V_start: -0.0213          # ml: CSF at its pulsatile steady state at 60 BPM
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
  options:
    model: motor_model_op.json  # about 0.63 mm: icpwb identify scenarios/identify.yaml --about 0.63 --structure spring
    horizon: 15
    disturbance: input
    observer_poles: [0.1, 0.15, 0.2]
    periodic_memory: true
    memory_lag: 2
    memory_gain: 0.5
reference:                  # the pulse's parameters that are not learnt
  baseline_mm: 0.63
  delay_s: 0.15
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 0.3
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs}
learning:
  learner: gp_ucb
  iterations: 40
  targets:                  # J = -sum w (m - r)^2 - lambda E
    - {metric: p2_p1, value: 1.0, weight: 1.0}
  cost_lambda: 1.0
  energy: mean_shift
  learn: [delay_s, magnitude_mm]
  delay_s: [0.0, 0.35]
  magnitude_mm: [0.05, 0.8]
  periods: 5
  epsilon_mm: 0.01
  max_settle_periods: 30
  baseline_periods: 5
  final_periods: 10
