format: trunkplan-scene/1
name: error-cases
description: >
  Queries a correct planner must refuse with the right MoveIt-style status: a start posture
  inside an obstacle, a start posture outside the section limits, a tip beyond the trunk's
  reach (|tip| > 1.345 m, the fully stretched length) and a tip inside an obstacle.
  Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
obstacles:
  - {name: block, shape: box, size: [0.2, 0.2, 0.2], position: [0.0, 0.0, 1.2]}
  - {name: crate, shape: box, size: [0.3, 0.3, 0.3], position: [0.45, 0.0, 0.6]}
queries:
  - name: start-in-collision
    mode: goal
    links: free
    start: {sections: [{s: 0.45, kappa: 0.0, phi: 0.0}, {s: 0.42, kappa: 0.0, phi: 0.0}, {s: 0.36, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.3, 0.0, 0.9], tolerance: 0.002}
    time_limit: 2.0
    expect: {status: START_STATE_IN_COLLISION}
  - name: start-out-of-limits
    mode: goal
    links: free
    start: {sections: [{s: 0.25, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}   # s1 < s_min = 0.30
    goal: {tip: [0.3, 0.0, 0.9], tolerance: 0.002}
    time_limit: 2.0
    expect: {status: START_STATE_INVALID}
  - name: unreachable-tip
    mode: posture
    links: free
    goal: {tip: [0.0, 0.9, 1.2], tolerance: 0.001}
    time_limit: 2.0
    expect: {status: NO_IK_SOLUTION}
  - name: tip-inside-obstacle
    mode: posture
    links: free
    goal: {tip: [0.45, 0.0, 0.6], tolerance: 0.001}
    time_limit: 2.0
    expect: {status: GOAL_IN_COLLISION}
