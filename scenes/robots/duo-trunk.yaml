format: trunkplan-robot/1
name: duo-trunk
description: Two-section extensible trunk (a short OctArm-like arm) so nothing is hard-wired to three sections.
assumptions:
  - A made-up robot for tests and examples; all values are assumptions.
sections:
  - name: base
    length: [0.30, 0.50]
    max_curvature: 4.0
    radius: 0.05
    dead_length: 0.03
  - name: tip
    length: [0.25, 0.45]
    max_curvature: 6.0
    radius: 0.04
    dead_length: 0.02
actuators:
  angles_deg: [90, 210, 330]
  ring_radius: [0.03, 0.024]
  pressure_kpa: [0, 700]
  speed: 0.12
  acceleration: 0.6
