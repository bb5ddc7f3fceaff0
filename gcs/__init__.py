"""The ground station: estimator, guidance, controller runner, supervisor, recorder.

For now it holds the scripted hover (``gcs.scripted_hover``) that flies the emulator over MAVLink,
and ``blimp demo`` (``stack.demo``), which starts the stack.
"""
