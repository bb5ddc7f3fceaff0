"""The ground station: estimator, guidance, controller runner, supervisor, recorder.

The MAVLink-only link check that once lived here as the scripted hover is ``bridge.link_check``
(``blimp link-check``); ``blimp demo`` (``stack.demo``) starts the stack.
"""
