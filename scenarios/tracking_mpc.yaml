# The paper's tracking experiment (Section IV.A, Table II) with the mpc controller:
# motor and balloon (in the phantom, whose ECG triggers the pulses), 60 BPM, baseline
# 0.63 mm, 0.5 mm pulses without negative magnitude, measurement noise, seed 1.
name: tracking_mpc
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
  noise:
    Motor.position: 0.002     # mm, encoder
    Phantom.ecg: 0.02         # mV
controller:
  type: mpc
  period: 0.01
  # measurements [position, ecg] and actuator current: from the roles
  options:
    model: motor_model_op_flat.json  # the paper's flat structure about 0.63 mm: icpwb identify scenarios/identify.yaml --about 0.63 --structure flat
    horizon: 15
reference:
  baseline_mm: 0.63
  delay_s: 0.06
  rise_s: 0.06
  up_s: 0.04
  fall_s: 0.06
  magnitude_mm: 0.5
  neg_magnitude_mm: 0.0
  down_s: 0.05
output: {dir: ../runs}
