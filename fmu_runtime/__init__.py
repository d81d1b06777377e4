"""The FMU runtime: everything between an FMI call and a model that is not model.

Staged into each FMU under a build-unique name (``fmu_runtime_<tag>``, docs/design.md,
section 9), beside the model package; a model package imports it as ``fmu_runtime``.
"""
