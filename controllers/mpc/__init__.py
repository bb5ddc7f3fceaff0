"""Linear MPC on OSQP (scheduled over operating points) and time-varying MPC (package)."""

from controllers.mpc.linear import (
    Design,
    DesignError,
    HeadingConfig,
    LinearMpc,
    MpcConfig,
    OsqpSettings,
    QpLayout,
    TimeVaryingMpc,
    build_layout,
    mpc_from_config,
)

__all__ = [
    "Design",
    "DesignError",
    "HeadingConfig",
    "LinearMpc",
    "MpcConfig",
    "OsqpSettings",
    "QpLayout",
    "TimeVaryingMpc",
    "build_layout",
    "mpc_from_config",
]
