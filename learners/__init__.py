"""torch learners: the navigator g_xi, differentiable rollouts, training, adaptation, RL baselines.

Imports ``references`` and ``ocp_snam``. Filled in by later issues.
"""
