"""The parts of ``benchmarks/jigsaws.py`` (TSC on the real JIGSAWS data, beside baselines):

* :mod:`.core`: arrays in, rows out: baselines on the pipeline's features, one scoring of
  every row with the product's evaluation (what the tests exercise);
* :mod:`.pipeline`: the product run as a user runs it (import, ``tsc-pipeline run``) and
  what it left in the warehouse and lake;
* :mod:`.report`: the results file (Markdown) and figure (PNG).

A package beside the scripts, not on the product's import path: ``benchmarks/ingest.py``
would shadow the ``ingest`` package for a module imported with ``benchmarks/`` first on
``sys.path``, so ``benchmarks/jigsaws.py`` puts the repository root first and the tests load
this package from its path.
"""
