format: trunkplan-scene/1
name: ring-insertion
description: >
  Insertion through a ring: a torus (hole radius 0.11 m) tilted 40° about y hangs in front of
  the trunk; the tip follows a straight path along the ring's axis through the hole while the
  rest of the trunk bends to thread it. Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
obstacles:
  - name: ring
    shape: mesh
    file: meshes/ring.stl
    position: [0.26, 0.0, 0.98]
    orientation: [0.0, 0.34202, 0.0, 0.939693]
queries:
  - name: thread-the-ring
    mode: follow
    links: free
    start: {sections: [{s: 0.3029, kappa: 1.1824, phi: -0.9200}, {s: 0.2817, kappa: 1.5431, phi: 1.8197}, {s: 0.2722, kappa: 1.7949, phi: 0.4004}]}
    # the start puts the tip on the path's first point (to 0.1 mm)
    goal: {path: [[0.18286, 0.00004, 0.88804], [0.26, 0.0, 0.98], [0.3243, 0.0, 1.0566]], tolerance: 0.002}
    time_limit: 10.0
    seed: 3
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
