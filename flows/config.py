"""One typed configuration of a pipeline run: :class:`PipelineConfig`, frozen and validated
once, when it is made. The command line builds it from its options, ``flows.nightly`` from a
flow run's parameters (a Prefect deployment keeps them flat, as ``tsc-pipeline serve``
registers them: :meth:`PipelineConfig.flow_parameters`).

Imports nothing heavy (the command line validates its options before Prefect is imported).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

from flows.defaults import (
    DEFAULT_DELTA,
    DEFAULT_RHO,
    EVALUATE_MAX_PROCEDURES,
    MODEL_RATE_HZ,
    PIPELINE_RATE_HZ,
)
from flows.runners import DEFAULT_RUNNER, RUNNERS
from schemas.topics import TASK_NAME_PATTERN


class ConfigError(ValueError):
    """An option out of range; ``option`` is the field's name, ``problem`` what is wrong."""

    def __init__(self, option: str, problem: str) -> None:
        super().__init__(f"{option} {problem}")
        self.option = option
        self.problem = problem


@dataclass(frozen=True)
class PipelineConfig:
    """What one run does (``tsc-pipeline run``'s options; CONTRACT.md section 3)."""

    data_root: str
    #: task for recordings whose metadata names none
    task: str | None = None
    #: TSC pruning fraction, in (0, 1]
    rho: float = DEFAULT_RHO
    #: TSC loop compaction threshold, >= 0
    delta: float = DEFAULT_DELTA
    #: stop after the lake and the procedures / rejected_recordings tables
    ingest_only: bool = False
    #: the lake's kinematics rate, Hz; None: :data:`flows.defaults.PIPELINE_RATE_HZ`
    rate_hz: float | None = None
    runner: str = DEFAULT_RUNNER
    #: an existing Dask scheduler (with ``runner="dask"``)
    dask_address: str | None = None
    #: parallel tasks of the local runner; None: the machine's cores
    workers: int | None = None
    #: the rate of the rows TSC works on, Hz; None: :data:`flows.defaults.MODEL_RATE_HZ`
    model_rate_hz: float | None = None
    #: read files rejected by an earlier run again
    retry_rejected: bool = False
    #: score every newly published model against its task's annotated procedures
    evaluate: bool = True
    #: score it on at most this many of them (a stable sample); None: every one
    evaluate_max: int | None = EVALUATE_MAX_PROCEDURES
    #: refit every newly published model this many times with other random states and store
    #: each kept cluster's stability, as ``tsc-pipeline stability`` does; 0: not assessed
    stability_refits: int = 0

    def __post_init__(self) -> None:
        if self.task is not None and not re.fullmatch(TASK_NAME_PATTERN, self.task):
            raise ConfigError("task", f"must be lower snake case (e.g. knot_tying), got "
                                      f"{self.task!r}")
        if self.dask_address and self.runner != "dask":
            raise ConfigError("dask_address", "needs --runner dask")
        if self.runner not in RUNNERS:
            raise ConfigError("runner", f"must be one of {list(RUNNERS)}, got {self.runner!r}")
        if not 0.0 < self.rho <= 1.0:
            raise ConfigError("rho", f"must be in (0, 1], got {self.rho}")
        if self.delta < 0:
            raise ConfigError("delta", f"must be >= 0, got {self.delta}")
        if self.rate_hz is not None and self.rate_hz <= 0:
            raise ConfigError("rate_hz", f"must be > 0, got {self.rate_hz}")
        if self.model_rate_hz is not None and self.model_rate_hz <= 0:
            raise ConfigError("model_rate_hz", f"must be > 0, got {self.model_rate_hz}")
        if self.evaluate_max is not None and self.evaluate_max < 1:
            raise ConfigError("evaluate_max", f"must be >= 1 (0 on the command line: every "
                                              f"procedure), got {self.evaluate_max}")
        if self.stability_refits < 0:
            raise ConfigError("stability_refits", f"must be >= 0 (0: not assessed), got "
                                                  f"{self.stability_refits}")

    @property
    def lake_rate(self) -> float:
        """The lake's kinematics rate this run uses, Hz."""
        return float(self.rate_hz or PIPELINE_RATE_HZ)

    @property
    def model_rate(self) -> float:
        """The rate of the rows TSC works on this run, Hz."""
        return float(self.model_rate_hz or MODEL_RATE_HZ)

    def flow_parameters(self) -> dict[str, Any]:
        """The fields as the nightly flow's (JSON) parameters."""
        return dataclasses.asdict(self)
