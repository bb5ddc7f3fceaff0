"""Orchestration: start the stack's processes by their commands, wait until ready, stop them by PID.

Above the product (it starts ``blimp`` subcommands as child processes), below the lab (``studies``).
"""
