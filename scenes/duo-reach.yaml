format: trunkplan-scene/1
name: duo-reach
description: >
  The two-section duo-trunk reaching over a small shelf past a ball: nothing in trunkplan is
  hard-wired to three sections. Convention: world = base frame, trunk starts along +z.
robot: duo-trunk
obstacles:
  - {name: ball, shape: sphere, radius: 0.07, position: [0.18, 0.0, 0.55]}
  - {name: shelf, shape: box, size: [0.3, 0.3, 0.02], position: [0.4, 0.0, 0.45]}
queries:
  - name: reach-over-shelf
    mode: posture
    links: free
    goal: {tip: [0.3958, -0.0105, 0.6392], tolerance: 0.002}
    time_limit: 5.0
    seed: 10
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: straight-to-shelf
    mode: goal
    links: free
    start: {sections: [{s: 0.40, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.3958, -0.0105, 0.6392], tolerance: 0.002}
    time_limit: 10.0
    seed: 10
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: live-ball-crossing
    # live mode (`trunkplan live`): the trunk starts in an S bend; the ball swings round and
    # crosses it at the end of section 1 while the two-section trunk holds its tip (its
    # self-motion: the bend swings about the base-tip line).
    mode: live
    links: free
    hold: tip
    tolerance: 0.005
    start: {sections: [{s: 0.40, kappa: 1.2, phi: 3.14159265}, {s: 0.35, kappa: 1.2, phi: 0.0}]}
    moving:
      - {obstacle: ball, waypoints: [[-0.11, 0.40, 0.41], [-0.11, -0.40, 0.41]], speed: 0.2}
    time_limit: 16.0
