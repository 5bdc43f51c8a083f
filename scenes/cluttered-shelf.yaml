format: trunkplan-scene/1
name: cluttered-shelf
description: >
  A two-board shelf in front of the trunk, cluttered with cans, a bottle and a boulder (mesh,
  PLY); the tip must reach into the upper compartment between the items. Boards at heights
  0.50 m and 0.86 m, shelf front at x = 0.33 m. Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
obstacles:
  - {name: board-low, shape: box, size: [0.32, 0.8, 0.02], position: [0.49, 0.0, 0.50]}
  - {name: board-high, shape: box, size: [0.32, 0.8, 0.02], position: [0.49, 0.0, 0.86]}
  - {name: back, shape: box, size: [0.02, 0.8, 1.0], position: [0.66, 0.0, 0.5]}
  - {name: side-left, shape: box, size: [0.32, 0.02, 1.0], position: [0.49, -0.41, 0.5]}
  - {name: side-right, shape: box, size: [0.32, 0.02, 1.0], position: [0.49, 0.41, 0.5]}
  - {name: can-1, shape: cylinder, radius: 0.035, length: 0.12, position: [0.45, -0.22, 0.57]}
  - {name: can-2, shape: cylinder, radius: 0.035, length: 0.12, position: [0.55, 0.24, 0.57]}
  - {name: bottle, shape: capsule, radius: 0.03, length: 0.16, position: [0.58, -0.05, 0.62]}
  - {name: orange, shape: sphere, radius: 0.04, position: [0.42, 0.2, 0.55]}
  - name: boulder
    shape: mesh
    file: meshes/boulder.ply
    position: [0.50, -0.26, 0.88]
    orientation: [0.0, 0.0, 0.3826834, 0.9238795]
queries:
  - name: reach-into-shelf
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002}
    time_limit: 20.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: shelf-posture
    mode: posture
    links: free
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002}
    time_limit: 10.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: shelf-posture-pointing-in
    mode: posture
    links: free
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002, direction: [1.0, 0.0, 0.0], angle_tolerance: 0.05}
    time_limit: 10.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: reach-into-shelf-pointing-in
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002, direction: [1.0, 0.0, 0.0], angle_tolerance: 0.05}
    time_limit: 20.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
