"""OctArm model (actuator mapping and pressures), controller protocol, adapter, simulated controller.

Public API (imported lazily so the CLI stays light; hardware has no command line of its own)::

    from trunkplan.hardware import OctArmModel, controller_from_url, Executor
    with controller_from_url("tcp://127.0.0.1:9750", robot) as ctl:
        record = Executor(ctl).execute(trajectory, rate_hz=100)
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "OctArmModel": "model", "Calibration": "model", "calibration_from_mapping": "model",
    "Controller": "controller", "FeedbackSample": "controller", "controller_from_url": "controller",
    "BACKENDS": "controller", "backend": "controller", "TcpController": "tcp", "InProcessController": "inprocess",
    "SimCore": "simcore", "SimulatedController": "sim", "SimulatorThread": "sim",
    "Executor": "executor", "ExecutionConfig": "executor", "ExecutionRecord": "executor",
    "Status": "executor", "Code": "executor",
    "Trajectory": "trajectory", "trajectory_from_plan": "trajectory", "trajectory_from_waypoints": "trajectory",
    "ControllerError": "errors", "ConnectionLost": "errors", "HandshakeError": "errors",
    "ProtocolError": "errors", "LimitViolation": "errors", "WatchdogTimeout": "errors",
    "ControllerFault": "errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'hardware' has no attribute {name!r}")
