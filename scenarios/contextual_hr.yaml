# The paper's future work: reference learning over the heart rate (contextual BO), where
# the rate can matter. CGP-UCB (Krause and Ong 2011) learns J over (delay, magnitude,
# heart rate) at 60 and at 150 BPM, with a mean term that bites (energy: mean_rise,
# lambda = 1: one % of mean rise costs as much as one unit of amplification) and delays
# up to 0.22 s, whose pulse (peak 0.28-0.32 s after the R peak) lies in diastole at 120
# and 150 BPM (ejection ends near 0.29 and 0.23 s there) and still ends inside the
# 0.4 s beat at 150 BPM, so that no pulse swallows the next trigger. The learnt model
# then recommends the pulse, with no further iteration, at 120 and 90 BPM, rates it never
# saw. The learning controller sets the phantom's heart rate (role heart_rate), as an
# experimenter sets a phantom's rate; each stage measures its own resting baseline
# first. Every stage is also run with theta* of the 60 BPM stage, what a non-contextual
# learner would use (summary: learning.evaluation; docs/figures.md).
name: contextual_hr
duration: 1200.0          # s at most: the run ends when the schedule is done
seed: 1
roles:                      # what each channel means: every layer finds channels by role
  icp: Phantom.icp
  ecg: Phantom.ecg
  position: Motor.position
  velocity: Motor.velocity
  current: Motor.current
  balloon_volume: Balloon.volume
  heart_rate: Phantom.heart_rate
plant:
  communication_step: 0.001
  fmus:
    Motor: {path: builtin:Motor}
    Balloon: {path: builtin:Balloon}
    Phantom: {path: builtin:Phantom, parameters: {heart_rate: 60}}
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
    periodic_memory: true       # d_hat of the last beat, indexed by beat phase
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
  down_s: 0.0                 # no negative dip: the pulse ends 0.16 s after its delay
output: {dir: ../runs}
learning:
  learner: cgp_ucb          # GP over (delay, magnitude, heart rate); UCB maximised at the current rate
  iterations: 36            # in all: the sum over the schedule
  random_points: 5
  beta: 2.0
  cost_lambda: 1.0
  energy: mean_rise         # E = (a0 r)^2, r the mean rise [%] (icpwb.learning.cost)
  delay_s: [0.0, 0.22]
  magnitude_mm: [0.2, 1.25]
  heart_rate_bpm: [40, 160] # scales the GP's heart-rate input
  periods: 5
  epsilon_mm: 0.01
  max_settle_periods: 30
  baseline_periods: 5
  final_periods: 10
  schedule:
    - {label: train 60 BPM, heart_rate_bpm: 60, iterations: 20}
    - {label: train 150 BPM, heart_rate_bpm: 150, iterations: 16}
    - {label: unseen 120 BPM, heart_rate_bpm: 120}
    - {label: unseen 90 BPM, heart_rate_bpm: 90}
