"""torch learners (issue 20; docs/learner.md): the navigator g_xi (``navigator``), differentiable rollouts
(``rollout``), training windows from reference files (``data``), the loss (``loss``), ``ocp-snam train``
(``train``, ``cli``) and the trained navigator as the online loop's weight policy (``policy``). The RL baselines
come with issue 18.

May import ``references`` and ``ocp_snam``, never ``paper``.
"""
