"""ocp_snam: the model and optimal-control core of GRL-SNAM, in layers (docs/architecture.md).

``physics`` (the array shim, barriers, energy terms, port-Hamiltonian steps) and ``geometry`` (grids, A*) sit
below ``robots`` (the robot protocol: ring, point agent), then ``sim`` and ``worlds``, ``ocp`` (the OCP layer,
stage and scene OCPs, shooting), ``nav`` (sensing, stages, the online loop), ``baselines``, ``plotting`` and
``evaluation``; ``settings`` (the one settings tree), ``scene``, ``errors``, ``io`` and ``parallel`` are the small
shared pieces at the top of the folder, and ``cli`` / ``commands`` the command line. This package never imports
``references``, ``learners`` or ``paper``, nor torch at module level.
"""

__version__ = "0.1.0"
