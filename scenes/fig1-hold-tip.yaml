format: trunkplan-scene/1
name: fig1-hold-tip
description: >
  The paper's Fig. 1 maneuver: from a straight start the tip is held while the end of
  section 2 moves sideways, bending the trunk around the space an obstacle would block.
  Convention (all shipped scenes): world frame = robot base frame, the trunk is mounted at
  the origin and starts along +z; positions in m, orientations [qx, qy, qz, qw].
robot: octarm-vi
obstacles:
  - name: ball
    shape: sphere
    radius: 0.08
    position: [0.22, 0.0, 0.75]
  - name: post
    shape: cylinder
    radius: 0.03
    length: 0.6
    position: [0.25, 0.25, 0.3]
queries:
  - name: hold-tip-bend-section-2
    mode: self_motion
    links: free                 # a straight trunk has no fixed-link self-motion (DESIGN §5)
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {section_end: {section: 2, point: [-0.19, 0.0, 0.80]}}
    planner: RRTConnect
    time_limit: 5.0
    seed: 1
    expect: {status: SUCCESS, max_tip_error: 0.001, min_clearance: 0.0}
  - name: reach-past-the-ball
    mode: goal
    links: free
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    goal: {tip: [0.40, 0.0, 0.80], tolerance: 0.002}
    time_limit: 10.0
    seed: 2
    expect: {status: SUCCESS, max_tip_error: 0.002, min_clearance: 0.0}
  - name: live-ball-crossing
    # live mode (`trunkplan live`): the ball swings in and crosses the trunk at the height of
    # section 2 while the tip is held; the body has to get out of its way.
    mode: live
    links: free
    hold: tip
    tolerance: 0.005
    start: {sections: [{s: 0.38, kappa: 0.0, phi: 0.0}, {s: 0.35, kappa: 0.0, phi: 0.0}, {s: 0.33, kappa: 0.0, phi: 0.0}]}
    moving:
      - {obstacle: ball, waypoints: [[0.45, 0.09, 0.60], [-0.45, 0.09, 0.60]], speed: 0.3}
    time_limit: 16.0
