"""The supervisor: arming, stale data, link loss, geofence, e-stop and the control lock, pure.

States (``SupervisorStatus.state``)::

    disarmed --arm (lock holder; estimate fresh + healthy, link up, review not failed, inside the geofence,
                    every preflight item passing or overridden)--> [arming]
    [arming] --vehicle reports armed--> armed          (no confirmation in arm_timeout_s -> disarmed)
    (a vehicle that already reports armed when this station has not ordered a disarm, e.g. after the
    station was restarted while the vehicle sat in its own failsafe, is taken over by the same "arm")
    armed --estimate stale > stale_hold_s / unhealthy, or controller failure--> hold (trim force)
    armed --outside the geofence--> hold (return: the controller flies back inside)
    hold  --condition cleared--> armed
    armed/hold --estimate stale > stale_failsafe_s, or link lost--> failsafe (zero force, disarm)
    armed/hold --guidance landed--> landed (disarm)
    any --estop (from anyone)--> estop (zero force, disarm) --reset_estop--> disarmed
    any armed state --disarm (lock holder)--> disarmed

While arming is pending the state stays "disarmed" (reason "arming: ...") but the controller's force
already flows, so the vehicle does not enter its own command-loss failsafe right after it arms.
The preflight (``gcs.preflight``): the station hands the supervisor the items evaluated at the moment of
an arm or override command (:meth:`Supervisor.set_preflight`); an arm is refused while an item fails,
unless the lock holder sent ``override`` naming it (a standing override is used up by the next arm and
lapses after ``preflight.override_valid_s``; link, estimator, geofence and the controller review cannot
be overridden). Every transition has a reason, kept in :attr:`Supervisor.transitions` (the process logs and
publishes them). Pure: the caller passes the time and every input; nothing is read from a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from blimp.config import require
from blimp.geofence import GeofenceConfig
from blimp.wire import OperatorAction, OperatorCommand, SupervisorState, Vec3
from gcs.preflight import PreflightConfig, PreflightItem

S = SupervisorState
DISARMED, ARMED, HOLD, FAILSAFE, ESTOP, LANDED = S.DISARMED, S.ARMED, S.HOLD, S.FAILSAFE, S.ESTOP, S.LANDED
STATES = tuple(SupervisorState)
FLYING = (ARMED, HOLD)
A = OperatorAction
LOCKED_ACTIONS = (A.ARM, A.DISARM, A.LAND, A.SELECT_CONTROLLER, A.RESET_ESTOP, A.OVERRIDE)
ACTIONS = tuple(OperatorAction)


@dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds of the supervisor."""

    stale_hold_s: float = 0.3
    """Estimate older than this (or unhealthy) -> hold on the trim force, s."""
    stale_failsafe_s: float = 1.0
    """Estimate older than this -> failsafe (zero force, disarm), s."""
    link_timeout_s: float = 2.0
    """No vehicle status for this long counts as link lost, s (the bridge reports at about 2 Hz)."""
    arm_timeout_s: float = 3.0
    """An arm not confirmed by the vehicle within this time is given up, s."""
    disarm_repeat_s: float = 1.0
    """Repeat the disarm order this often while the vehicle still reports armed, s."""
    geofence: GeofenceConfig = field(default_factory=GeofenceConfig)
    preflight: PreflightConfig = field(default_factory=PreflightConfig)
    """The preflight check's limits (``[gcs.supervisor.preflight]``, ``gcs.preflight``)."""

    def validate(self) -> None:
        for name in ("stale_hold_s", "stale_failsafe_s", "link_timeout_s", "arm_timeout_s", "disarm_repeat_s"):
            v = getattr(self, name)
            require(math.isfinite(v) and v > 0, f"{name} must be finite and > 0, got {v}")
        require(self.stale_failsafe_s > self.stale_hold_s,
                f"stale_failsafe_s ({self.stale_failsafe_s}) must exceed stale_hold_s ({self.stale_hold_s})")
        self.geofence.validate()
        self.preflight.validate()


@dataclass(frozen=True)
class Inputs:
    """What the supervisor looks at each control tick."""

    now_ns: int
    estimate_age_s: float
    """Seconds since the last healthy estimate (NaN: none yet); a brief unhealthy spell (a marker
    occluded during a turn) counts as age, not as an immediate hold."""
    estimate_healthy: bool
    link_ok: bool
    """The bridge reports the link up and its report is fresh."""
    vehicle_armed: bool
    controller_ok: bool
    """The last controller step succeeded (after any fallback)."""
    position_ned_m: Vec3
    landed: bool = False
    """Guidance finished a landing."""
    controller_status: str = ""
    """The controller's last status (for the hold reason)."""


@dataclass(frozen=True)
class Transition:
    stamp_ns: int
    from_state: str
    to_state: str
    reason: str


@dataclass
class Decision:
    """What the station should do this tick."""

    state: str
    force: str
    """"controller" (fly the controller's force), "trim" (hold the trim force), "zero", or "none" (publish nothing)."""
    vehicle_cmds: list[tuple[str, str]] = field(default_factory=list)
    """(action, reason) orders for the bridge."""
    return_point_ned_m: Vec3 | None = None
    """Set on a geofence breach: guidance should fly here."""
    armed_now: bool = False
    """The vehicle just confirmed arming: guidance and controller start from here."""


@dataclass(frozen=True)
class CommandReply:
    accepted: bool
    reason: str


@dataclass(frozen=True)
class Override:
    """An operator's override of a failed preflight item, standing for the next arm."""

    item: str
    operator: str
    stamp_ns: int
    reason: str
    """The item's reason when it was overridden (what the operator accepted)."""


class Supervisor:
    """The state machine of the module docstring."""

    def __init__(self, config: SupervisorConfig | None = None) -> None:
        self.config = config or SupervisorConfig()
        self.config.validate()
        self.state = DISARMED
        self.reason = "started"
        self.lock_holder = ""
        self.transitions: list[Transition] = []
        self._arm_pending_ns: int | None = None
        self._last: Inputs | None = None
        self._review_failed: str | None = None
        self._hold_kind = ""
        self._pending_cmds: list[tuple[str, str]] = []
        self._last_disarm_ns: int | None = None
        self._disarm_wanted = False
        self.preflight: tuple[PreflightItem, ...] = ()
        """The preflight items last handed over (empty: none evaluated; nothing then blocks)."""
        self.overrides: dict[str, Override] = {}
        """Standing overrides by item name (used up by the next arm)."""
        self.used_overrides: tuple[Override, ...] = ()
        """The overrides the last accepted arm went ahead with."""

    @property
    def arming(self) -> bool:
        return self._arm_pending_ns is not None

    def set_review_failure(self, why: str | None) -> None:
        """The selected controller's design-review failure (None: it did not fail); blocks arming."""
        self._review_failed = why

    def set_preflight(self, items: tuple[PreflightItem, ...]) -> None:
        """The preflight as evaluated now (the station calls this before passing on an arm or override)."""
        self.preflight = tuple(items)

    def standing_overrides(self, now_ns: int) -> dict[str, Override]:
        """The overrides that still stand at ``now_ns`` (lapsed ones are dropped)."""
        valid_ns = round(self.config.preflight.override_valid_s * 1e9)
        self.overrides = {k: o for k, o in self.overrides.items() if now_ns - o.stamp_ns <= valid_ns}
        return self.overrides

    def preflight_blocking(self, now_ns: int) -> list[PreflightItem]:
        """The failed items without a standing override."""
        standing = self.standing_overrides(now_ns)
        return [it for it in self.preflight if it.failed and it.name not in standing]

    def _go(self, state: SupervisorState, reason: str, now_ns: int, same_state: bool = False) -> None:
        """Enter ``state`` for ``reason``; staying in a state is a transition only with ``same_state``."""
        if state == self.state and (not same_state or reason == self.reason):
            return
        self.transitions.append(Transition(now_ns, self.state, state, reason))
        self.state, self.reason = state, reason

    def _disarm(self, reason: str, now_ns: int) -> None:
        self._arm_pending_ns = None
        self._disarm_wanted = True
        self._pending_cmds.append(("disarm", reason))
        self._last_disarm_ns = now_ns

    # -- operator commands ------------------------------------------------------------------------

    def may_edit(self, operator: str) -> bool:
        """Only the lock holder may arm, disarm, land, select controllers and edit targets."""
        return bool(operator) and operator == self.lock_holder

    def command(self, cmd: OperatorCommand, now_ns: int) -> CommandReply:
        """Apply an operator command; the reply says whether it was accepted and why (not)."""
        a, who = cmd.action, cmd.operator
        if a not in ACTIONS:
            return CommandReply(False, f"unknown command {a!r}")
        if a == "estop":
            self._go(ESTOP, f"estop by {who or 'anonymous'}", now_ns)
            self._disarm(f"estop by {who or 'anonymous'}", now_ns)
            return CommandReply(True, "estop")
        if a == "take_lock":
            if not who:
                return CommandReply(False, "take_lock needs an operator name")
            if self.lock_holder and self.lock_holder != who:
                return CommandReply(False, f"control lock is held by {self.lock_holder}")
            self.lock_holder = who
            return CommandReply(True, f"control lock taken by {who}")
        if a == "release_lock":
            if self.lock_holder != who:
                return CommandReply(False, f"{who} does not hold the control lock")
            self.lock_holder = ""
            return CommandReply(True, f"control lock released by {who}")
        if not self.may_edit(who):
            return CommandReply(False, f"{a} refused: {who or 'anonymous'} does not hold the control lock"
                                f" (holder: {self.lock_holder or 'nobody'})")
        if a == "reset_estop":
            if self.state != ESTOP:
                return CommandReply(False, "reset_estop: not in estop")
            self._go(DISARMED, f"estop reset by {who}", now_ns)
            return CommandReply(True, "estop reset")
        if a == "disarm":
            if self.state == ESTOP:
                return CommandReply(True, "already stopped (estop)")
            self._disarm(f"disarm by {who}", now_ns)
            self._go(DISARMED, f"disarm by {who}", now_ns, same_state=True)
            return CommandReply(True, "disarm")
        if a == "arm":
            return self._arm(who, now_ns)
        if a == "override":
            return self._override(cmd.argument, who, now_ns)
        return CommandReply(True, a)  # land / select_controller: the station carries them out

    def _arm(self, who: str, now_ns: int) -> CommandReply:
        if self.state in FLYING:
            return CommandReply(False, f"arm: already {self.state}")
        if self.state == ESTOP:
            return CommandReply(False, "arm refused: in estop (reset_estop first)")
        vehicle_armed = self._last is not None and self._last.vehicle_armed
        if vehicle_armed and self._disarm_wanted:
            return CommandReply(False, "arm refused: the vehicle still reports armed (disarm pending)")
        why = self._not_armable()
        if why:
            return CommandReply(False, f"arm refused: {why}")
        blocking = self.preflight_blocking(now_ns)
        if blocking:
            hint = [it.name for it in blocking if it.overridable]
            return CommandReply(False, "arm refused: preflight failed: " + "; ".join(it.line() for it in blocking)
                                + (f" (override: {', '.join(hint)})" if hint else ""))
        used = tuple(o for name, o in self.overrides.items() if any(it.name == name and it.failed
                                                                     for it in self.preflight))
        self.used_overrides = used
        self.overrides = {}
        if used:
            who = f"{who}, preflight overridden: " + ", ".join(f"{o.item} by {o.operator}" for o in used)
        self._arm_pending_ns = now_ns
        self._disarm_wanted = False
        self._pending_cmds.append(("arm", f"arm by {who}"))
        if vehicle_armed:
            # a vehicle armed with no station flying it (this station was restarted; the vehicle sits in its
            # own command-loss failsafe at zero thrust): take it over, the setpoints bring it out of failsafe
            self._go(DISARMED, f"arming: taking over the vehicle, which reports armed with no station flying "
                               f"it (its own failsafe), requested by {who}", now_ns, same_state=True)
            return CommandReply(True, "arming (take over)")
        self._go(DISARMED, f"arming: requested by {who}, waiting for the vehicle", now_ns, same_state=True)
        return CommandReply(True, "arming")

    def _override(self, name: str, who: str, now_ns: int) -> CommandReply:
        """Let the next arm go ahead despite the failed preflight item ``name``."""
        if self.state in FLYING or self.arming:
            return CommandReply(False, f"override refused: already {'arming' if self.arming else self.state}")
        item = next((it for it in self.preflight if it.name == name), None)
        if item is None:
            names = ", ".join(it.name for it in self.preflight) or "none evaluated yet"
            return CommandReply(False, f"override refused: no preflight item {name!r} (items: {names})")
        if not item.overridable:
            return CommandReply(False, f"override refused: {name} cannot be overridden (the supervisor does not "
                                f"fly without it): {item.reason}")
        if not item.failed:
            return CommandReply(False, f"override refused: {name} does not fail ({item.result}: {item.reason})")
        self.overrides[name] = Override(name, who, now_ns, item.reason)
        return CommandReply(True, f"preflight override of {name} by {who} for the next arm: {item.reason} "
                            f"(measured {item.measured}, limit {item.limit})")

    def note_link(self, link_ok: bool) -> None:
        """The link state as of now (an operator command between ticks sees the latest bridge report)."""
        if self._last is not None and self._last.link_ok != link_ok:
            self._last = replace(self._last, link_ok=link_ok)

    def _not_armable(self) -> str:
        last = self._last
        c = self.config
        if last is None:
            return "no input yet"
        if not math.isfinite(last.estimate_age_s):
            return "no state estimate yet"
        if last.estimate_age_s > c.stale_hold_s:
            return f"estimate stale ({last.estimate_age_s:.2f} s)"
        if not last.estimate_healthy:
            return "estimate unhealthy"
        if not last.link_ok:
            return "vehicle link down"
        if self._review_failed:
            return f"controller design review failed: {self._review_failed}"
        if not c.geofence.contains(last.position_ned_m):
            return "outside the geofence"
        return ""

    # -- the tick ---------------------------------------------------------------------------------

    def update(self, inp: Inputs) -> Decision:
        """One control tick: transitions from the inputs, and what to do now."""
        self._last = inp
        c = self.config
        now = inp.now_ns
        age = inp.estimate_age_s
        # the age counts unhealthy time too; 1 ns of slack keeps "0.3 s" from reading as 0.30000000000000004
        stale = not math.isfinite(age) or age > c.stale_hold_s + 1e-9
        dead = not math.isfinite(age) or age > c.stale_failsafe_s + 1e-9
        d = Decision(self.state, "none")
        if self._arm_pending_ns is not None:
            if inp.vehicle_armed:
                self._arm_pending_ns = None
                d.armed_now = True
                self._go(ARMED, "vehicle confirmed arming", now)
            elif (now - self._arm_pending_ns) * 1e-9 > c.arm_timeout_s:
                self._arm_pending_ns = None
                self._go(DISARMED, f"arming not confirmed by the vehicle within {c.arm_timeout_s:g} s", now,
                         same_state=True)
                self._disarm("arming timed out", now)
            elif dead or not inp.link_ok:
                self._go(DISARMED, "arming abandoned: " + ("estimate lost" if dead else "link lost"), now,
                         same_state=True)
                self._disarm("arming abandoned", now)
        if self.state in FLYING:
            if not inp.vehicle_armed:
                self._go(DISARMED, "vehicle reports disarmed (its own failsafe or an RC switch?)", now)
                self._disarm_wanted = False
            elif dead:
                why = ("no estimate" if not math.isfinite(age)
                       else f"estimate stale {age:.2f} s > {c.stale_failsafe_s:g} s")
                self._go(FAILSAFE, why, now)
                self._disarm(why, now)
            elif not inp.link_ok:
                self._go(FAILSAFE, "vehicle link lost", now)
                self._disarm("vehicle link lost", now)
            elif inp.landed and not d.armed_now:
                self._go(LANDED, "landed", now)
                self._disarm("landed", now)
            elif stale:
                self._hold_kind = "trim"
                self._go(HOLD, f"estimate stale {age:.2f} s > {c.stale_hold_s:g} s"
                         + ("" if inp.estimate_healthy else " (unhealthy)"), now)
            elif not inp.controller_ok:
                self._hold_kind = "trim"
                self._go(HOLD, "controller failure: holding the trim force"
                         + (f" ({inp.controller_status})" if inp.controller_status else ""), now)
            elif not c.geofence.contains(inp.position_ned_m):
                if not (self.state == HOLD and self._hold_kind == "return"):
                    d.return_point_ned_m = c.geofence.return_point(inp.position_ned_m)
                    p = inp.position_ned_m
                    self._hold_kind = "return"
                    self._go(HOLD, f"geofence breach at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) m: returning to "
                             f"({d.return_point_ned_m[0]:.1f}, {d.return_point_ned_m[1]:.1f}, "
                             f"{d.return_point_ned_m[2]:.1f})", now)
            elif self.state == HOLD:
                self._go(ARMED, f"recovered from hold ({self.reason})", now)
        d.state = self.state
        if self.state == ARMED or (self.state == HOLD and self._hold_kind == "return"):
            d.force = "controller"
        elif self.state == HOLD:
            d.force = "trim"
        elif self._arm_pending_ns is not None:
            d.force = "controller"
        elif self.state in (FAILSAFE, ESTOP, LANDED) or self._disarm_wanted:
            d.force = "zero" if inp.vehicle_armed else "none"
        if (self._disarm_wanted and inp.vehicle_armed and self._arm_pending_ns is None
                and self._last_disarm_ns is not None and (now - self._last_disarm_ns) * 1e-9 >= c.disarm_repeat_s):
            self._pending_cmds.append(("disarm", f"repeat: vehicle still armed ({self.reason})"))
            self._last_disarm_ns = now
        if not inp.vehicle_armed and self._arm_pending_ns is None:
            self._disarm_wanted = False
        d.vehicle_cmds, self._pending_cmds = self._pending_cmds, []
        return d

    def take_commands(self) -> list[tuple[str, str]]:
        """Vehicle orders produced outside a tick (estop, disarm), to send at once."""
        out, self._pending_cmds = self._pending_cmds, []
        return out
