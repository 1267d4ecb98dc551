model Plant "Monolithic reference plant: Motor + Balloon + Phantom in one model"
  // The same connections the co-simulation master makes between the three FMUs; solving
  // them in one model gives the reference that co-simulation errors are measured against.
  Motor motor "Linear motor and syringe piston";
  Balloon balloon "Balloon catheter and fluid line";
  Phantom phantom "Brain phantom";
  input Real current(unit="A", start=0.0) "Motor current command";
  input Real heart_rate(unit="1/min", start=60.0) "Heart rate of the phantom";
  output Real position(unit="mm") "Piston position";
  output Real velocity(unit="mm/s") "Piston velocity";
  output Real icp(unit="mmHg") "Intracranial pressure";
  output Real ecg(unit="mV") "Synthetic ECG";
  output Real balloon_volume(unit="ml") "Balloon volume";
  output Real load_force(unit="N") "Fluid force on the piston";
equation
  motor.current = current;
  motor.load_force = balloon.load_force;
  balloon.position = motor.position;
  balloon.icp = phantom.icp;
  phantom.balloon_volume = balloon.volume;
  phantom.heart_rate = heart_rate;
  position = motor.position;
  velocity = motor.velocity;
  icp = phantom.icp;
  ecg = phantom.ecg;
  balloon_volume = balloon.volume;
  load_force = balloon.load_force;
end Plant;
