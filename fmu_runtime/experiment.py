"""The default experiment of the FMUs and of the master: one definition (docs/design.md,
section 4). The build writes it into each FMU's ``DefaultExperiment`` (modelDescription.xml
and documentation/index.html), the slave classes declare it to pythonfmu / pythonfmu3, and
the master's and the command line's defaults are these values. Times in s."""

#: Start of the simulated time.
START_TIME = 0.0
#: End of the simulated time: the paper's 20 s.
STOP_TIME = 20.0
#: Communication step of plant and controller.
STEP_SIZE = 1e-3
