"""The ``spacerobot`` command line: argument parsing on top of the orchestrator.

Nothing in the project imports this package; the console script calls
:func:`orchestrator.cli.main.main`. Sub-commands import their heavy
dependencies (Dask, matplotlib, libcosim) only when they run.
"""
