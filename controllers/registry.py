"""The controllers by name: a plain mapping from name to its preset and its constructor.

``REGISTRY[name]`` holds how to make the preset config of a controller for an airframe and how to
build the controller from a config. :func:`build_controller` applies a settings table (``[gcs.pid]``,
``[gcs.mpc]``, ... in ``config/gcs.toml``, or what ``blimp tune pid --out`` writes) over the preset,
with the same typed checks as every config, so the ground station, the scenarios and the campaigns fly
the same tuned controller. Adding a controller: write the law (``step``/``reset``, see
``controllers.base``), then add one :class:`Entry` here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from blimp.config import overlay
from blimp.params import THESIS_BLIMP, AirshipParams
from controllers.base import Controller


class UnknownControllerError(ValueError):
    """A controller name that is not in :data:`REGISTRY`."""


@dataclass(frozen=True)
class Entry:
    """One controller of the registry."""

    description: str
    preset: Callable[[AirshipParams], Any]
    """The default config for an airframe (a frozen dataclass)."""
    build: Callable[[Any, AirshipParams], Controller]
    """The controller from a config and the model parameters it believes in."""


def _pid_preset(params: AirshipParams) -> Any:
    from controllers.pid import PidConfig

    return PidConfig()


def _pid_build(config: Any, params: AirshipParams) -> Controller:
    from controllers.pid import PidController

    return PidController(config, params)


def _smc_preset(which: str) -> Callable[[AirshipParams], Any]:
    def preset(params: AirshipParams) -> Any:
        from controllers.smc import SmcConfig

        return {"tuned": SmcConfig.tuned, "thesis": SmcConfig.thesis, "lqr": SmcConfig}[which]()

    return preset


def _smc_build(config: Any, params: AirshipParams) -> Controller:
    from controllers.smc import SmcController

    return SmcController(config, params)


def _mpc_preset(params: AirshipParams) -> Any:
    from controllers.mpc import MpcConfig

    return MpcConfig.for_airframe(params)


def _mpc_build(time_varying: bool) -> Callable[[Any, AirshipParams], Controller]:
    def build(config: Any, params: AirshipParams) -> Controller:
        from controllers.mpc import mpc_from_config

        return mpc_from_config(config, params, time_varying=time_varying)

    return build


REGISTRY: dict[str, Entry] = {
    "pid": Entry("cascaded PID (anti-windup, derivative on measurement, trim feed-forward)", _pid_preset, _pid_build),
    "smc": Entry("sliding mode, the tuned preset (SmcConfig.tuned)", _smc_preset("tuned"), _smc_build),
    "mpc": Entry("linear MPC on OSQP, scheduled operating points (MpcConfig.for_airframe)", _mpc_preset,
                 _mpc_build(False)),
    "tvmpc": Entry("time-varying MPC, re-linearised every step", _mpc_preset, _mpc_build(True)),
    "smc_thesis": Entry("sliding mode with the thesis's values (SmcConfig.thesis)", _smc_preset("thesis"),
                        _smc_build),
    "smc_lqr": Entry("sliding mode with the LQR-optimal surface (SmcConfig())", _smc_preset("lqr"), _smc_build),
}
CONTROLLER_NAMES = ("pid", "smc", "mpc", "tvmpc")
"""The controllers the ground station builds and ``blimp scenario compare`` runs by default, in this order."""


def entry(name: str) -> Entry:
    """The registry entry of ``name``; raises :class:`UnknownControllerError` listing the known names."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise UnknownControllerError(f"unknown controller {name!r}; choose from {', '.join(REGISTRY)}") from None


def controller_config(name: str, params: AirshipParams = THESIS_BLIMP,
                      settings: Mapping[str, Any] | None = None, path: str | None = None) -> Any:
    """The config ``name`` flies: its preset for ``params`` with ``settings`` (a TOML table) laid over it.

    A bad key or value raises :class:`blimp.config.ConfigError` naming it under ``path`` (default ``name``;
    the ground station passes ``gcs.<name>``, so an unknown key reads "unknown key 'kp_x' in gcs.pid").
    """
    preset = entry(name).preset(params)
    return overlay(preset, dict(settings), path or name) if settings else preset


def build_controller(name: str, params: AirshipParams = THESIS_BLIMP,
                     settings: Mapping[str, Any] | None = None) -> Controller:
    """Controller ``name`` built on the model parameters ``params`` (see :func:`controller_config`)."""
    return entry(name).build(controller_config(name, params, settings), params)
