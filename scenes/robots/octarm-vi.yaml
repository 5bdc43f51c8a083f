format: trunkplan-robot/1
name: octarm-vi
description: >
  OctArm-VI-like three-section pneumatic trunk (Walker et al., McMahan et al. 2006): three
  extensible sections, each bent by three groups of McKibben actuators, tapering from base to tip.
assumptions:
  - Published numbers for OctArm VI are scarce. Section lengths, extension ranges and tube radii
    are estimates from photographs and the field-trial papers (trunk about 1.1 m long at rest,
    base diameter about 11 cm tapering towards the tip); they are not measured values.
  - Curvature limits are assumed from the tightest bends visible in published figures.
  - Dead lengths stand for the rigid end plates between sections (assumed 3, 2.5 and 2 cm).
  - Actuator ring radii, the 0-800 kPa pressure range, actuator speed and acceleration are
    assumptions sized for a pneumatic trunk of this scale; hardware/ reads calibration below.
sections:                       # base first
  - name: base
    length: [0.30, 0.45]        # arc-length limits s_min, s_max [m]
    max_curvature: 4.5          # [1/m]
    radius: 0.055               # tube radius for collision [m]
    dead_length: 0.03           # [m]
  - name: middle
    length: [0.28, 0.42]
    max_curvature: 5.5
    radius: 0.045
    dead_length: 0.025
  - name: tip
    length: [0.26, 0.40]
    max_curvature: 7.0
    radius: 0.035
    dead_length: 0.02
actuators:
  angles_deg: [90, 210, 330]    # bending actuator groups around each section
  ring_radius: [0.033, 0.027, 0.021]   # per section [m]
  pressure_kpa: [0, 800]
  speed: 0.10                   # max actuator length rate [m/s]
  acceleration: 0.5             # [m/s^2]
  calibration:                  # ASSUMED, not measured: p = offset + gain * l per actuator [kPa],
    model: affine               # mapping each section's in-limit actuator length range onto 0-800 kPa
    gain_kpa_per_m: [3060.7, 3279.4, 3375.2]     # one a section (or one list of 3 a section)
    offset_kpa: [-781.9, -781.9, -748.6]
