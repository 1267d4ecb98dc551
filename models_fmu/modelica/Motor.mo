model Motor "Linear motor driving the syringe piston (current-controlled forcer, moving mass, friction)"
  // Sign convention: positive position pushes the piston in and inflates the balloon.
  // Units inside the equations: mm, mm/s, N, A, kg (1 N = 1000 kg.mm/s2).
  // Values are of the order of a small tubular linear motor (e.g. a LinMot P01-23 class
  // stator with a light slider) coupled to a 30 mm syringe; they are a plausible bench,
  // not a datasheet copy. Coulomb friction and the balloon load are the unmodelled
  // effects that a linear (A, B) model identified around one operating point misses,
  // which is why an MPC without a disturbance observer shows offsets on plateaus.
  parameter Real mass(unit="kg") = 0.5 "Moving mass: slider, coupling rod and syringe piston";
  parameter Real k_force(unit="N/A") = 10.0 "Force constant of the motor (force per phase current)";
  parameter Real damping(unit="N.s/m") = 50.0 "Viscous friction of rod bearing and piston seal";
  parameter Real F_coulomb(unit="N") = 2.0 "Coulomb (dry) friction force of the piston seal";
  parameter Real v_coulomb(unit="mm/s") = 5.0 "Velocity scale of the tanh-smoothed Coulomb friction";
  input Real current(unit="A", start=0.0) "Motor current command (current-controlled drive)";
  input Real load_force(unit="N", start=0.0) "Force of the fluid on the piston, opposing inflation";
  output Real position(unit="mm", start=0.63) "Piston position (0 = fully retracted)";
  output Real velocity(unit="mm/s", start=0.0) "Piston velocity";
  Real friction(unit="N") "Total friction force (viscous + smoothed Coulomb)";
  Real force(unit="N") "Net force on the moving mass";
equation
  friction = damping * velocity / 1000.0 + F_coulomb * tanh(velocity / v_coulomb);
  force = k_force * current - friction - load_force;
  der(position) = velocity;
  mass * der(velocity) = 1000.0 * force;
end Motor;
