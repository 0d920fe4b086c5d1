"""Figures, one module per family, sharing :mod:`ocp_snam.plotting.style` (Agg backend, atomic save, drawing
primitives): :mod:`~ocp_snam.plotting.rollout` (``rollout.png``), :mod:`~ocp_snam.plotting.online_correction`
(fig:online-correction-mechanism), :mod:`~ocp_snam.plotting.ocp_solution` (``solution.png`` of ``ocp solve``) and
:mod:`~ocp_snam.plotting.evaluation` (the dashboard and the paths figure). Figures draw; the numbers they show are
computed elsewhere (e.g. :mod:`ocp_snam.nav.analysis`)."""
