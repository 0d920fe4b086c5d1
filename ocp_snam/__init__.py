"""ocp_snam: the model and optimal-control core of GRL-SNAM.

Scenes, robots, the energy written once for numpy / CasADi / torch, port-Hamiltonian dynamics,
episode simulation, grid planners, metrics, plotting and the ``ocp-snam`` CLI.
This package never imports ``references``, ``learners`` or torch at module level.
"""

__version__ = "0.1.0"
