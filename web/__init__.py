"""The operator's viser web UI: shows state, plans and targets, publishes operator commands (no control logic)."""
