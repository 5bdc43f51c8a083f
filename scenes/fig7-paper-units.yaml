format: trunkplan-scene/1
name: fig7-paper-units
description: >
  The paper's Fig. 7 example in its own (dimensionless) units: a three-section trunk from the
  origin to the tip [1, 1, 1] with rigid-link lengths l1 = 5, l2 = 4, l3 = 3 and dihedral
  angles θ1 = 2π/3, θ2 = 0. The paper does not state r1; r1 = 3 (inside its bounds
  [1.268, 4.732] from eq. (4)) is our assumption. The robot is inline, with limits wide
  enough for the figure's deep bends. Convention: world = base frame, trunk starts along +z.
robot:
  format: trunkplan-robot/1
  name: fig7-trunk
  description: Made-up trunk sized to the paper's Fig. 7 (units of the figure, not metres).
  sections:
    - {name: s1, length: [1.0, 14.0], max_curvature: 0.8, radius: 0.15}
    - {name: s2, length: [1.0, 10.0], max_curvature: 0.8, radius: 0.12}
    - {name: s3, length: [1.0, 6.0], max_curvature: 0.8, radius: 0.10}
queries:
  - name: dihedral-to-fig7
    mode: self_motion
    links: fixed               # keeps l = (5, 4, 3): the start is the same skeleton with θ1 = θ2 = 0
    start: {sections: [{s: 7.3900, kappa: 0.3980, phi: 3.0490}, {s: 7.0160, kappa: 0.4936, phi: 2.4020}, {s: 4.2080, kappa: 0.6541, phi: -1.7810}]}
    goal: {redundancy: {r1: 3.0, theta1: 2.0943951, theta2: 0.0}}
    time_limit: 5.0
    seed: 7
    expect: {status: SUCCESS, max_tip_error: 0.001}
  - name: reach-1-1-1
    mode: posture
    links: fixed
    start: {sections: [{s: 7.3900, kappa: 0.3980, phi: 3.0490}, {s: 7.0160, kappa: 0.4936, phi: 2.4020}, {s: 4.2080, kappa: 0.6541, phi: -1.7810}]}
    goal: {tip: [1.0, 1.0, 1.0], tolerance: 0.001}
    time_limit: 5.0
    seed: 7
    expect: {status: SUCCESS, max_tip_error: 0.001}
