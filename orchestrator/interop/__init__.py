"""The closed loop in other FMI tools: SSP export, libcosim, ecos, fmpy's SSP runner, C hosts."""
