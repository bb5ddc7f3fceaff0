"""The control lock between browsers: one holds control, the others watch (pure, no I/O).

The ground station's supervisor owns the lock of record (``SupervisorStatus.lock_holder``, changed by
``operator/command`` take_lock/release_lock); this model keeps the browsers of one dashboard from
fighting before the supervisor answers and when it is not running. A browser may take the lock when
nobody in this dashboard holds it and the supervisor does not report another holder; when the
supervisor reports someone else (another dashboard or a script), the local holder loses it.
E-stop is never gated by the lock.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_NAME = re.compile(r"^[A-Za-z0-9_.@ -]{1,40}$")


def check_operator_name(name: str) -> str:
    """The stripped name, or ValueError saying what is wrong with it."""
    name = name.strip()
    if not _NAME.match(name):
        raise ValueError(f"operator name {name!r} must be 1-40 letters, digits, spaces or _ . @ -")
    return name


@dataclass
class ControlLock:
    holder_client: int | None = None
    holder_name: str = ""
    gcs_holder: str | None = None
    """Holder the supervisor last reported (None: no supervisor status yet)."""

    def take(self, client_id: int, name: str) -> str:
        """Try to take the lock; returns "" on success, else why not."""
        name = check_operator_name(name)
        if self.holder_client is not None and self.holder_client != client_id:
            return f"control is held by {self.holder_name}"
        if self.gcs_holder and self.gcs_holder != name:
            return f"the ground station reports control held by {self.gcs_holder}"
        self.holder_client, self.holder_name = client_id, name
        return ""

    def release(self, client_id: int) -> bool:
        if self.holder_client != client_id:
            return False
        self.holder_client, self.holder_name = None, ""
        return True

    def on_gcs_holder(self, holder: str) -> None:
        self.gcs_holder = holder
        if holder and self.holder_client is not None and holder != self.holder_name:
            self.holder_client, self.holder_name = None, ""

    def holds(self, client_id: int) -> bool:
        return self.holder_client == client_id

    def describe(self, client_id: int) -> str:
        if self.holder_client == client_id:
            confirmed = self.gcs_holder == self.holder_name
            return f"you ({self.holder_name}) hold control" + ("" if confirmed else " (ground station not confirmed)")
        if self.holder_client is not None:
            return f"control held by {self.holder_name}"
        if self.gcs_holder:
            return f"control held by {self.gcs_holder} (elsewhere)"
        return "control is free"
