"""The pipeline's two clocks, as plain numbers: this module imports nothing, so the command
line can show them in its help without importing pyarrow or numpy.

* :data:`DEFAULT_RATE_HZ`: the common clock of the lake's kinematics (``--rate-hz``): every
  procedure is aligned to it at ingest (``ingest.align``).
* :data:`DEFAULT_MODEL_RATE_HZ`: the rate of the rows TSC works on (``--model-rate-hz``): the
  features step keeps every ``stride``-th kinematics row, ``stride = round(lake rate / model
  rate)`` (``ingest.features.model_rows``).
"""

from __future__ import annotations

DEFAULT_RATE_HZ = 30.0
#: 10 Hz: surgical motions are well under 2 Hz, and on the simulator's recordings TSC at 10 Hz
#: found the true suturing boundaries with F1 0.83 (±1 s) against 0.60 at 30 Hz, with a third
#: of the fit time (DPGMM over fewer, less autocorrelated frames).
DEFAULT_MODEL_RATE_HZ = 10.0
