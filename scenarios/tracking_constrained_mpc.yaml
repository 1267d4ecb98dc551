# The MPC against its constraints: a fast, large pulse (1.6 mm in 20 ms: 80 mm/s on the
# ramps) against a velocity limit of 60 mm/s and a current limit of 1.0 A, with the
# offset-free MPC of tracking_offset_free_mpc. The plan rides the current bound and the
# velocity bounds on the ramps and the position floor between pulses; the summary counts
# the ticks each constraint was active at the QP's solution (controller.active_ticks)
# beside the violations counted from the 1 kHz traces. The plan keeps to half the
# velocity limit (velocity_backoff 0.5): the identified model's velocity state reads
# about 0.6x the plant's peak velocity (docs/figures.md).
name: tracking_constrained_mpc
duration: 30.0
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
    Phantom: {path: builtin:Phantom, parameters: {heart_rate: 60}}
  connections:
    - Balloon.load_force -> Motor.load_force
    - Motor.position -> Balloon.position
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  limits:
    velocity: {min: -60.0, max: 60.0}   # mm/s
    current: {min: -1.0, max: 1.0}      # A
  noise:
    Motor.position: 0.002     # mm, encoder
    Phantom.ecg: 0.02         # mV
controller:
  type: offset_free_mpc
  period: 0.01
  # measurements [position, ecg] and actuator current: from the roles
  options:
    model: motor_model_op.json  # about 0.63 mm: icpwb identify scenarios/identify.yaml --about 0.63 --structure spring
    horizon: 15
    velocity_backoff: 0.5       # the plan's velocity bound: 30 mm/s
    count_active: true          # summary: controller.active_ticks
    disturbance: input          # B_d = B, C_d = 0 (docs/figures.md: robust where the output form is not)
    observer_poles: [0.1, 0.15, 0.2]
    periodic_memory: true       # d_hat of the last beat, indexed by time since trigger
    memory_lag: 2               # ticks the estimate trails the disturbance
    memory_gain: 0.5            # memory moves halfway to each new beat: filters noise
    # defaults: memory_on_change: reshape, undershoot_mm: 0.0, brake_lead_s: 0.006 (docs/scenarios.md)
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.02
  up_s: 0.08
  fall_s: 0.02
  magnitude_mm: 1.6
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs}
