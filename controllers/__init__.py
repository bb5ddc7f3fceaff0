"""Pure control laws behind one interface (PID, sliding mode, MPC on OSQP): arrives with the controllers issue.

They build on ``blimp.model`` (the one nonlinear model) and ``blimp.linearize`` (trim, linearisation, ZOH).
"""
