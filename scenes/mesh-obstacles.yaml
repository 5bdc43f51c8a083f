format: trunkplan-scene/1
name: mesh-obstacles
description: >
  Mesh obstacles in two formats: a lumpy boulder (OBJ, scaled 1.5x) beside the trunk and a
  pipe section (GLB) lying across its reach; the tip must get past both. The meshes come from
  scenes/make_meshes.py. Convention: world = base frame, trunk starts along +z.
robot: octarm-vi
obstacles:
  - name: rock
    shape: mesh
    file: meshes/rock.obj
    scale: 1.5
    position: [0.27, 0.05, 0.55]
  - name: pipe
    shape: mesh
    file: meshes/pipe.glb
    position: [-0.05, 0.28, 0.95]
    orientation: [0.7071068, 0.0, 0.0, 0.7071068]   # pipe axis along world y
queries:
  - name: over-the-rock
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.40, 0.10, 0.80], tolerance: 0.002}
    time_limit: 20.0
    seed: 6
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: into-the-pipe
    mode: posture
    links: free
    goal: {tip: [-0.05, 0.20, 0.95], tolerance: 0.002}
    time_limit: 10.0
    seed: 6
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
