# modulation_90bpm split as on the paper's bench: this host runs the learner (GP-UCB,
# ask/tell, /learning in its run file); the offset-free MPC and the plant run on the
# target at the link's far end (scenarios/bench_target_90bpm.yaml, docs/link.md):
#   icpwb bench serve scenarios/bench_target_90bpm.yaml --listen udp://127.0.0.1:47021 --pacing none
#   icpwb run scenarios/modulation_90bpm_link.yaml            # or --link URL to override
name: modulation_90bpm_link
duration: 600.0           # s of the target's time at most
seed: 1
link: udp://127.0.0.1:47021
roles:                      # what each channel means: every layer finds channels by role
  icp: Phantom.icp
  ecg: Phantom.ecg
  position: Motor.position
  velocity: Motor.velocity
  current: Motor.current
  balloon_volume: Balloon.volume
plant:                      # the target's plant, for the checks of the learning section (not stepped here)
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
output: {dir: ../runs}
learning:
  learner: gp_ucb          # a name in the icpwb.learners registry (icpwb plugins lists them)
  iterations: 20
  random_points: 5
  beta: 2.0
  cost_lambda: 1.0
  energy: mean_shift        # E = (p_mean - p_mean_base)^2 (docs/figures.md); sum: the literal formula
  delay_s: [0.0, 0.2]
  magnitude_mm: [0.2, 1.25]
  periods: 5                # counted beats per iteration
  epsilon_mm: 0.01          # memory settled: max |d'_k - d_k| below this
  max_settle_periods: 30    # beats waited at most; then scored anyway, flagged
  baseline_periods: 5
  final_periods: 10
