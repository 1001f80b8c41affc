"""sim_bridge: the nonlinear pneumatic actuator and its bridge to the CAN bus."""
