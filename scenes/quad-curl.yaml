format: trunkplan-scene/1
name: quad-curl
description: >
  The four-section quad-trunk: self-motion in the general n-section redundancy (radii r1, r2
  and dihedrals θ1, θ2, θ3; 2n - 3 = 5 numbers) with fixed links, the tip held, beside a
  pillar. Convention: world = base frame, trunk starts along +z.
robot: quad-trunk
obstacles:
  - {name: pillar, shape: cylinder, radius: 0.05, length: 1.0, position: [-0.1, -0.3, 0.5]}
queries:
  - name: turn-the-chain
    mode: self_motion
    links: fixed
    start: {sections: [{s: 0.28, kappa: 1.5, phi: 0.0}, {s: 0.26, kappa: 1.5, phi: 1.5}, {s: 0.24, kappa: 2.0, phi: 3.0}, {s: 0.22, kappa: 2.0, phi: -1.5}]}
    goal: {redundancy: {radii: [0.5693, 0.8113], dihedrals: [1.5159, -2.3728, -2.4644]}}
    time_limit: 10.0
    seed: 11
    expect: {status: SUCCESS, max_tip_error: 0.001, min_clearance: 0.0}
