format: trunkplan-robot/1
name: quad-trunk
description: Four-section slender trunk with four actuator groups a section, so nothing is hard-wired to three sections.
assumptions:
  - A made-up robot for tests and examples; all values are assumptions.
sections:
  - name: s1
    length: [0.22, 0.34]
    max_curvature: 5.0
    radius: 0.04
    dead_length: 0.02
  - name: s2
    length: [0.20, 0.32]
    max_curvature: 6.0
    radius: 0.035
    dead_length: 0.02
  - name: s3
    length: [0.18, 0.30]
    max_curvature: 7.0
    radius: 0.03
    dead_length: 0.015
  - name: s4
    length: [0.16, 0.28]
    max_curvature: 8.0
    radius: 0.025
    dead_length: 0.0
actuators:
  angles_deg: [0, 90, 180, 270]
  ring_radius: [0.025, 0.022, 0.018, 0.015]
  pressure_kpa: [0, 600]
  speed: 0.08
  acceleration: 0.4
