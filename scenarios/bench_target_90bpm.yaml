# The target side of modulation_90bpm over a link (docs/link.md): the plant and the
# offset-free MPC of modulation_90bpm.yaml, the pulse's delay and magnitude set by the
# host that learns them (scenarios/modulation_90bpm_link.yaml). Serve it with
#   icpwb bench serve scenarios/bench_target_90bpm.yaml --listen udp://127.0.0.1:47021 --pacing none
name: bench_target_90bpm
duration: 600.0           # s at most: the run ends when the host says learning is done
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
  magnitude_mm: 1.0           # the host sets delay and magnitude over the link
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs}
