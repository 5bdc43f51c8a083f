format: trunkplan-scene/1
name: singular-configurations
description: >
  The singular configurations of the paper's Figs. 8 and 9 on octarm-vi. Fig. 8(a): the
  farthest tip on the axis, only reachable fully stretched (every section at s_max, straight).
  Fig. 8(b): the rigid links in one line, tilted 20° from the axis, with the trunk bent to fit
  them (r1 = l1 + l2 and |tip| = l1 + l2 + l3). Fig. 9: the flat triangle r1 = l1 + l2, where
  θ2 is undefined. Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
queries:
  - name: fig8a-fully-stretched
    mode: posture
    links: free
    goal: {tip: [0.0, 0.0, 1.345], tolerance: 0.001}
    time_limit: 5.0
    seed: 8
    expect: {status: SUCCESS, max_tip_error: 0.001}
  - name: fig8b-links-in-a-line
    mode: posture
    links: fixed               # the start's links (0.41, 0.375, 0.35) sum to |tip|
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.388191, 0.0, 1.066547], tolerance: 0.001}
    time_limit: 5.0
    seed: 8
    expect: {status: SUCCESS, max_tip_error: 0.001}
  - name: fig9-flat-triangle
    mode: self_motion
    links: fixed
    start: {sections: [{s: 0.38, kappa: 1.2, phi: 0.0}, {s: 0.35, kappa: 1.0, phi: 1.0}, {s: 0.33, kappa: 1.5, phi: 2.0}]}
    goal: {redundancy: {r1: 0.7788563, theta1: -2.4337028, theta2: 0.0}}
    time_limit: 5.0
    seed: 9
    expect: {status: SUCCESS, max_tip_error: 0.001}
