"""The closed loop in other FMI tools: SSP export, libcosim, ecos, fmpy's SSP runner, C hosts."""

# the tools orchestrator.interop.hosts.run_tool runs an SSP in (here, not in hosts: the
# command line offers them as choices without loading hosts' numpy and master)
TOOLS = ("libcosim", "ecos", "ecos-cli", "fmpy")
