model Motor "Linear motor driving the syringe piston (current-controlled forcer, moving mass, friction)"
  // Sign convention: positive position pushes the piston in and inflates the balloon.
  // Units inside the equations: mm, mm/s, N, A, kg (1 N = 1000 kg.mm/s2).
  // Values are of the order of a small tubular linear motor (e.g. a LinMot P01-23 class
  // stator with a light slider) coupled to a 30 mm syringe; they are a plausible bench,
  // not a datasheet copy. Coulomb friction and the balloon load are the unmodelled
  // effects that a linear (A, B) model identified around one operating point misses,
  // which is why an MPC without a disturbance observer shows offsets on plateaus.
  //
  // Non-idealities of a real drive train, all off at the defaults (each default leaves
  // the ideal equations' floating-point operations unchanged, so traces stay bit-identical):
  //  - Stribeck friction: a breakaway force F_stribeck above the Coulomb force, decaying
  //    as exp(-(v/v_stribeck)^2) (Armstrong-Helouvry, Dupont, Canudas de Wit 1994,
  //    Automatica 30:1083), sharing the tanh sign smoothing of the Coulomb term.
  //  - Current-loop bandwidth: the drive's current follows the command through a
  //    first-order lag of time constant tau_current (0: the current is the command).
  //  - Spindle backlash: the nut (motor side, mass - m_piston) drives the piston
  //    (m_piston) through a play of `backlash` mm, a smooth dead-zone spring k_contact with
  //    contact damping d_contact. Friction and fluid load act on the piston. position and
  //    velocity stay the motor (encoder) side; `piston` is the piston (0: no play, one mass).
  //  - Encoder quantisation: `encoder` is position rounded to the nearest multiple of
  //    q_encoder, q*floor(x/q + 1/2) (an output only: no state depends on it, so the
  //    solver never steps over the jump).
  // Fast values (a small tau_current, a stiff contact) need a smaller solver.step than
  // RK4's 1 ms: RK4 is stable for |lambda|*h < 2.78 (lag: h < 2.78*tau_current; contact:
  // h < 2.78/sqrt(k_contact*1000/m_piston)).
  //
  // The `bench` preset (docs/figures.md, scenarios/bench/) and its sources: a brushless
  // servo (EC motor with a current-controlled servo amplifier, e.g. maxon ESCON class)
  // turning a lead screw that pushes the syringe plunger, under a 100 Hz controller.
  //  - F_stribeck = 0.6 N, v_stribeck = 2 mm/s: a breakaway 1.3x the 2 N Coulomb force of
  //    the elastomer plunger seal (static/kinetic ratios of 1.2-1.5 for elastomer seals and
  //    lubricated contacts, Armstrong-Helouvry et al. 1994); the Stribeck velocity is set
  //    at the lower end the 1 ms tanh smoothing can resolve (v_coulomb = 5 mm/s).
  //  - tau_current = 0.16 ms: a current-loop bandwidth of about 1 kHz, the order of a PI
  //    current loop around an EC motor's electrical time constant L/R of 0.1-1 ms (maxon
  //    EC and ESCON datasheets give terminal inductance, resistance and a tens-of-kHz
  //    current-controller cycle); needs solver.step <= 0.4 ms.
  //  - backlash = 0.02 mm: the axial play of a rolled lead screw or ball-screw nut
  //    without preload (catalogue values of tens of micrometres; anti-backlash nuts are
  //    below 10 um). k_contact = 200 N/mm stands for the softest elements of the chain
  //    (plunger rod, rubber stopper, clamp; the screw itself is 100+ N/um), m_piston =
  //    0.05 kg, d_contact = 0.06 N.s/mm (damping ratio about 0.3). The contact resonance,
  //    sqrt(k_contact*1000/m_piston) = 2000 rad/s (318 Hz), needs solver.step < 1.4 ms and
  //    lies above the 100 Hz controller's Nyquist frequency (at 20 N/mm it sits at 100 Hz,
  //    where the offset-free MPC's observer goes unstable).
  //  - q_encoder = 0.001 mm: a 500-count incremental encoder read in quadrature (2000
  //    counts per turn) on a 2 mm lead screw.
  parameter Real mass(unit="kg") = 0.5 "Moving mass: slider, coupling rod and syringe piston";
  parameter Real k_force(unit="N/A") = 10.0 "Force constant of the motor (force per phase current)";
  parameter Real damping(unit="N.s/m") = 50.0 "Viscous friction of rod bearing and piston seal";
  parameter Real F_coulomb(unit="N") = 2.0 "Coulomb (dry) friction force of the piston seal";
  parameter Real v_coulomb(unit="mm/s") = 5.0 "Velocity scale of the tanh-smoothed Coulomb friction";
  parameter Real F_stribeck(unit="N") = 0.0 "Breakaway force above the Coulomb force at rest (Stribeck; 0: off)";
  parameter Real v_stribeck(unit="mm/s") = 2.0 "Stribeck velocity: the breakaway excess decays as exp(-(v/v_stribeck)^2)";
  parameter Real tau_current(unit="s") = 0.0 "Time constant of the drive's current loop (0: ideal)";
  parameter Real backlash(unit="mm") = 0.0 "Total axial play of the spindle nut (0: no play, one rigid mass)";
  parameter Real k_contact(unit="N/mm") = 200.0 "Contact stiffness of nut and piston once the play is taken up";
  parameter Real d_contact(unit="N.s/mm") = 0.06 "Contact damping of nut and piston";
  parameter Real m_piston(unit="kg") = 0.05 "Share of the moving mass on the piston side of the play";
  parameter Real q_encoder(unit="mm") = 0.0 "Resolution of the position encoder (0: exact)";
  input Real current(unit="A", start=0.0) "Motor current command (current-controlled drive)";
  input Real load_force(unit="N", start=0.0) "Force of the fluid on the piston, opposing inflation";
  output Real position(unit="mm", start=0.63) "Motor-side position (0 = fully retracted); the piston's without backlash";
  output Real velocity(unit="mm/s", start=0.0) "Motor-side velocity";
  output Real piston(unit="mm") "Piston position (position when there is no backlash)";
  output Real encoder(unit="mm") "Position as the encoder reads it (quantised to q_encoder)";
  Real friction(unit="N") "Total friction force (viscous + smoothed Coulomb and Stribeck)";
  Real force(unit="N") "Net force on the moving mass (without backlash)";
  Real drive_current(unit="A", start=0.0) "Current of the lagging current loop";
  Real applied(unit="A") "Current in the motor";
  Real x_piston(unit="mm", start=0.63) "Piston position when there is backlash";
  Real v_piston(unit="mm/s", start=0.0) "Piston velocity when there is backlash";
  Real v_friction(unit="mm/s") "Velocity of the surface friction acts on";
  Real stretch(unit="mm") "Compression of the contact beyond the play (smooth dead zone)";
  Real engaged(unit="1") "Smooth 0..1 indicator of contact, for the contact damping";
  Real contact(unit="N") "Force of the nut on the piston";
equation
  v_friction = if backlash > 0 then v_piston else velocity;
  friction = damping * v_friction / 1000.0
             + (F_coulomb + F_stribeck * exp(-(v_friction / v_stribeck) ^ 2)) * tanh(v_friction / v_coulomb);
  der(drive_current) = if tau_current > 0 then (current - drive_current) / tau_current else 0.0;
  applied = if tau_current > 0 then drive_current else current;
  force = k_force * applied - friction - load_force;
  stretch = 0.5 * (position - x_piston - 0.5 * backlash + sqrt((position - x_piston - 0.5 * backlash) ^ 2 + (0.01 * backlash) ^ 2))
            + 0.5 * (position - x_piston + 0.5 * backlash - sqrt((position - x_piston + 0.5 * backlash) ^ 2 + (0.01 * backlash) ^ 2));
  engaged = 1.0 - 0.5 * (tanh((position - x_piston + 0.5 * backlash) / (0.01 * backlash + 1e-9))
                         - tanh((position - x_piston - 0.5 * backlash) / (0.01 * backlash + 1e-9)));
  contact = k_contact * stretch + d_contact * engaged * (velocity - v_piston);
  der(position) = velocity;
  mass * der(velocity) = if backlash > 0 then 1000.0 * (k_force * applied - contact) * mass / (mass - m_piston)
                         else 1000.0 * force;
  der(x_piston) = if backlash > 0 then v_piston else 0.0;
  der(v_piston) = if backlash > 0 then 1000.0 * (contact - friction - load_force) / m_piston else 0.0;
  piston = if backlash > 0 then x_piston else position;
  encoder = if q_encoder > 0 then q_encoder * floor(position / q_encoder + 0.5) else position;
end Motor;
