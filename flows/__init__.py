"""Prefect flows (thin wrappers) and the ``tsc-pipeline`` command line.

The logic lives in ``tsc/``, ``ingest/`` and ``warehouse/``; the modules here only wire it
into Prefect tasks and flows:

- :mod:`flows.ingest_flow`   recordings -> lake + ``procedures`` / ``rejected_recordings``
- :mod:`flows.features_flow` lake kinematics -> per-task standardised feature matrices
- :mod:`flows.training_flow` features -> fitted TSC -> model artifact + warehouse rows
- :mod:`flows.nightly`       the chain of the three, retraining only tasks with new procedures
- :mod:`flows.artifacts`     fitted model -> warehouse rows (pure Python), atomic model files
- :mod:`flows.runners`       task runner choice (threads or Dask)
- :mod:`flows.summary`       the end-of-run summary and progress lines
- :mod:`flows.demo`          synthetic recordings for ``tsc-pipeline demo``
- :mod:`flows.defaults`      every run default, in one place (imports nothing heavy)
- :mod:`flows.config`        ``PipelineConfig``: one run's options, typed and validated once
- :mod:`flows.commands`      the command table (``Command``, ``register``), shared with ``reports``
- :mod:`flows.cli`           ``tsc-pipeline`` (``python -m flows.cli``)

Importing this package sets Prefect environment defaults *before* Prefect is imported
(Prefect reads its settings at import time), so that the ephemeral server does not time out
on a cold machine and no telemetry is attempted. Values already in the environment win.
"""

from __future__ import annotations

import os

#: Environment defaults applied on import (``os.environ.setdefault``).
PREFECT_ENV_DEFAULTS: dict[str, str] = {
    # The ephemeral API server runs DB migrations on first start (15-19 s measured on 2
    # cores), close to Prefect's 20 s default: give a cold CI machine room.
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120",
    "DO_NOT_TRACK": "1",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    # The ephemeral server's own services log their shutdown as errors (its task-run
    # recorder, cancelled mid-flush after a run of a few hundred files, prints "Error flushing
    # 1 events" and tracebacks after a run that succeeded): nothing a user can act on, and
    # the run's own failures reach the flow as exceptions. Set it to WARNING to see them.
    "PREFECT_LOGGING_SERVER_LEVEL": "CRITICAL",
}


def apply_prefect_env_defaults(extra: dict[str, str] | None = None) -> None:
    """Set :data:`PREFECT_ENV_DEFAULTS` (and ``extra``) where the environment has no value."""
    for key, value in {**PREFECT_ENV_DEFAULTS, **(extra or {})}.items():
        os.environ.setdefault(key, value)


apply_prefect_env_defaults()
