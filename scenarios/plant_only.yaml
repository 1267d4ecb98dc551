# The uncontrolled plant: the motor is parked (braked) at the 0.63 mm baseline, so the
# balloon sees a constant piston position; the phantom beats at 60 BPM.
name: plant_only
duration: 20.0            # s, simulated
seed: 1
roles:                      # what each channel means: every layer finds channels by role
  icp: Phantom.icp
  ecg: Phantom.ecg
  balloon_volume: Balloon.volume
plant:
  communication_step: 0.001   # s; 1 ms keeps the co-simulation error below 0.01 mm rms
  fmus:                       # stepped in this order (Gauss-Seidel)
    Balloon:
      path: builtin:Balloon
    Phantom:
      path: builtin:Phantom
      parameters: {heart_rate: 60}
  connections:
    - Phantom.icp -> Balloon.icp
    - Balloon.volume -> Phantom.balloon_volume
  inputs:
    Balloon.position: 0.63    # mm: motor parked at baseline
  noise:
    Phantom.icp: 0.0          # mmHg std of the pressure sensor
  # limits: the defaults of the bound roles (icp: 0..40 mmHg); `limits: {icp: null}` removes it
controller:
  type: none
output:
  dir: ../runs
