"""Every default tolerance and timing constant of the hardware package, each with its reason."""

#: Actuator-length slack in limit checks [m]: a setpoint computed from a limit-exact
#: posture must not be refused for float round-off (1 µm is far below encoder resolution).
LENGTH_SLACK = 1e-6

#: Pressure slack in limit checks [kPa], for the same reason.
PRESSURE_SLACK = 1e-6

#: Relative slack on the actuator speed limit: the planner's time law is built on samples,
#: so a segment between two waypoints may exceed the limit by a few percent of discretisation.
SPEED_REL = 0.05

#: Start tolerance [m], max actuator-length difference between the controller's measured
#: posture and the first waypoint (MoveIt's allowed_start_tolerance idea). 5 mm is a few
#: string-encoder counts on an OctArm and well below a visible posture change.
START_TOLERANCE = 0.005

#: Start position tolerance [m]: the largest distance between the section ends (the tip among
#: them) of the measured posture and of the first waypoint. Actuator lengths alone do not bound
#: the posture: 4 mm of length is 0.1 rad of bend in a section of the OctArm, and three sections
#: bent so put the tip 18 cm away. The controller goes from wherever it is to the first setpoint
#: with no collision check, so that gap must be small.
START_POSITION_TOLERANCE = 0.01

#: Path tolerance [m]: abort when a measured actuator length is further than this from the
#: setpoint it acknowledges. First-order lag at 0.1 m/s and tau = 20 ms is 2 mm, so 20 mm
#: means the trunk is not following (blocked, slipping, wrong calibration).
PATH_TOLERANCE = 0.02

#: Goal tolerance [m]: after the last setpoint the executor keeps commanding the final
#: posture until every actuator is this close, then holds.
GOAL_TOLERANCE = 0.002

#: Duration monitor: abort after expected * DURATION_SCALE + DURATION_MARGIN seconds.
DURATION_SCALE = 1.2
DURATION_MARGIN = 0.5

#: No feedback for this many control periods (and at least FEEDBACK_TIMEOUT_MIN s) means the
#: controller stalled: a live controller sends feedback at its control rate. The floor is twice
#: the controller watchdog: a simulated controller sharing an oversubscribed 2-core machine (load
#: 3-4) showed gaps of 100 ms while alive; a stalled one is caught 0.2 s after its last word.
FEEDBACK_TIMEOUT_PERIODS = 10
FEEDBACK_TIMEOUT_MIN = 0.2
#: A setpoint not acknowledged by feedback received this long after it was sent [s] (at least; 5
#: feedback timeouts when those are longer): the controller applies nothing. A controller that
#: applies nothing leaves the trunk where it is, so this waits out a loaded machine's stalls
#: (200 ms ones were seen) rather than fail a healthy stream.
ACK_TIMEOUT_MIN = 1.0

#: Time before each send deadline the executor polls instead of sleeping [s]: a sleeping thread
#: wakes up to ~1 ms late on a loaded machine, which alone would break the 2 ms p99 jitter target.
SPIN = 0.001

#: Python thread switch interval while streaming [s]. With the default 5 ms a busy thread (the
#: embedded simulator, a web server) can hold the GIL for 5 ms when the executor's deadline comes;
#: 0.2 ms measured p99 send jitter 5.7 -> 1.9 ms at 100 Hz against an in-process simulator.
SWITCH_INTERVAL = 2e-4

#: SCHED_FIFO priority of the streaming thread where the OS allows it (as ros2_control does). A
#: thread that sleeps wakes late whenever both CPUs are busy: on the loaded 2-core development VM
#: p99 send jitter at 100 Hz was 1.2–2.9 ms at normal priority and 0.06–0.08 ms under FIFO. Low
#: (10 of 99) so kernel threads and a real controller's own RT tasks still come first.
REALTIME_PRIORITY = 10

#: Controller watchdog [s]: no setpoint for this long while streaming -> hold and fault.
WATCHDOG = 0.1

#: The control (feedback) rate [Hz] and watchdog [s] a controller's HELLO may announce; anything
#: else (NaN, 0, a watchdog it does not have) fails the handshake. The stall checks are built on
#: these numbers: at 0.01 Hz "3 feedback periods" would be 300 s of streaming blind. The simulated
#: controller (``trunkplan controller-sim``) takes the same ranges.
CONTROLLER_RATE_HZ = (10.0, 10000.0)
CONTROLLER_WATCHDOG_S = (0.001, 60.0)

#: Time constant of the simulated actuators' first-order response [s].
SIM_TAU = 0.02

#: Control (and feedback) rate of the simulated controller [Hz].
SIM_RATE_HZ = 500.0

#: While idle (no command for IDLE_AFTER s, nobody waiting for or listening to feedback) a
#: receiving thread reads the controller's feedback this often [s] instead of at every frame: the
#: frames wait in the socket and are all decoded, 50 wake-ups a second instead of 500. A command,
#: a wait for feedback or a feedback listener makes it read every frame again at once.
IDLE_READ = 0.02
IDLE_AFTER = 2.0
