format: trunkplan-scene/1
name: narrow-window
description: >
  A wall 0.40 m in front of the trunk with an 0.18 m x 0.18 m window centred at height 0.75 m;
  the tip must reach 0.15 m behind the wall through the window. Four boxes make the wall.
  Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
obstacles:
  - {name: wall-bottom, shape: box, size: [0.04, 1.2, 0.66], position: [0.42, 0.0, 0.33]}
  - {name: wall-top, shape: box, size: [0.04, 1.2, 0.56], position: [0.42, 0.0, 1.12]}
  - {name: wall-left, shape: box, size: [0.04, 0.51, 0.18], position: [0.42, -0.345, 0.75]}
  - {name: wall-right, shape: box, size: [0.04, 0.51, 0.18], position: [0.42, 0.345, 0.75]}
queries:
  - name: through-the-window
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.56, 0.0, 0.75], tolerance: 0.002}
    time_limit: 20.0
    seed: 4
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: window-posture
    mode: posture
    links: free
    goal: {tip: [0.56, 0.0, 0.75], tolerance: 0.002}
    time_limit: 10.0
    seed: 4
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
