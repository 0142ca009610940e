"""``chairodom router``: a Zenoh router in a Python process (no zenohd needed)."""

from __future__ import annotations

import logging
from pathlib import Path

from chairodom.bus import BusOptions, StopFlag, open_session

__all__ = ["run_router"]

log = logging.getLogger("chairodom.router")


def run_router(
    listen: tuple[str, ...], extra: dict | None = None, config: Path | None = None
) -> int:
    """``config``: a Zenoh router configuration to start from (TLS, users, access
    control); ``listen`` endpoints, when given, replace its own."""
    stop = StopFlag()
    opts = BusOptions(connect=(), listen=listen, mode="router", extra=extra or {}, config=config)
    with open_session(opts):
        log.info("router listening on %s", ", ".join(listen) or f"the endpoints of {config}")
        while not stop.wait(1.0):
            pass
    return 0
