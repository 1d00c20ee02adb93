"""The logger service behind ``itire run``: acquisition, estimation, alerts and storage joined.

Modules:

* :mod:`itire.service.core` -- :class:`LoggerService` (threads, signals, watchdog, session life cycle).
* :mod:`itire.service.estimation` -- the estimation stage and its backends (inline or a child process).
* :mod:`itire.service.notify` -- sd_notify (READY, WATCHDOG, STATUS).
* :mod:`itire.service.status` -- the JSON status file that ``itire monitor`` reads.
* :mod:`itire.service.logs` -- the structured log lines on stdout (journald-aware, secrets redacted).
* :mod:`itire.service.faults` -- the ``ITIRE_FAULT`` test hooks of the fault campaign.
* :mod:`itire.service.sim` -- simulated sensor nodes on a bus (``itire demo``, ``itire run --simulate``).
"""

from itire.service.core import (
    LoggerService,
    ServiceOptions,
    alert_config_for,
    parse_storage_settings,
)
from itire.service.logs import setup_logging

__all__ = ["LoggerService", "ServiceOptions", "alert_config_for", "parse_storage_settings", "setup_logging"]
