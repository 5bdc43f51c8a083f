"""OctArm model (actuator mapping and pressures), controller protocol, adapter, simulated controller."""
