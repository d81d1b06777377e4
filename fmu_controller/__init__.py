"""Model-free adaptive RBF-NN controller of the flexible-joint space robot (Zhou).

Modules: :mod:`.trajectory` (desired trajectories), :mod:`.rbf` (network, H, Q,
adaptation), :mod:`.laws` (sliding surface, torques, parameters),
:mod:`.interface` (FMI variable table) and ``FlexJointController.py`` (the thin
pythonfmu slave). Never imports ``fmu_plant``.
"""
