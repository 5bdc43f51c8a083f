format: trunkplan-scene/1
name: shelf-scan
description: >
  The cluttered shelf as a depth sensor sees it: scenes/clouds/shelf-scan.npy, a synthetic
  640×480 depth scan ray-cast from the cluttered-shelf scene by scenes/make_scan.py (camera
  behind and above the base, 2 mm range noise, about 112 000 points), modelled as fcl octree
  voxels of 1 cm (clearance conservative by at most √3 cm). No primitive obstacles: the tip
  reaches into the upper compartment through the scan alone, the second time pointing into the
  shelf (tip direction +x).
robot: octarm-vi
obstacles:
  - {name: scan, shape: pointcloud, file: clouds/shelf-scan.npy, resolution: 0.01}
queries:
  - name: reach-into-scanned-shelf
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002}
    time_limit: 20.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: reach-into-scanned-shelf-pointing-in
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.46, 0.02, 0.68], tolerance: 0.002, direction: [1.0, 0.0, 0.0], angle_tolerance: 0.05}
    time_limit: 20.0
    seed: 5
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
