"""Settings as frozen dataclasses, with defaults from the paper's hyperparameter table (tab:hyperparams).

Build them from defaults, a JSON/YAML file or ``key=value`` overrides with :func:`build`; nothing here is
module-level mutable state.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

from ocp_snam.errors import InputError

T = TypeVar("T")


@dataclass(frozen=True)
class BarrierSettings:
    """IPC barrier ``b(d; dhat)`` with the paper's clamps (values in [0, v_penalty], slopes in [-g_max, 0])."""

    dhat: float = 0.3          # m, barrier activation distance (paper: 0.28--1.0)
    g_max: float = 200.0       # |b'| clamp
    v_penalty: float = 200.0   # value clamp, reached only deep inside an obstacle

    @cached_property
    def knee(self) -> tuple[float, float]:
        """``(d_c, b(d_c))``: where the IPC slope reaches ``-g_max`` (see :func:`ocp_snam.physics.barriers.ipc_knee`)."""
        from ocp_snam.physics.barriers import ipc_knee

        return ipc_knee(self.dhat, self.g_max)


@dataclass(frozen=True)
class RingSettings:
    """Hyperelastic ring: q = (c_x, c_y, s). Masses, damping and geometry from tab:hyperparams."""

    n_ctrl: int = 20
    K: int = 240
    M_o: float = 1.5           # frame (centre) mass
    M_s: float = 1.0           # scale mass
    gamma_o: float = 4.0       # nominal frame damping: the initial mu
    gamma_s: float = 2.0       # intrinsic scale damping (material), not adapted
    k_bulk: float = 1.5        # area stiffness
    s_min: float = 0.6         # minimum admissible scale: s_target's floor and the planners' radius s_min * r
    delta: float = 4.0         # 1/m, slope of the clearance-dependent scale target
    s_floor: float = 0.3       # collapse barrier: an IPC barrier on s - s_floor ...
    s_floor_dhat: float = 0.25  # ... active below s_floor + s_floor_dhat ...
    k_floor: float = 5.0       # ... with this weight (inside E_obj, so also scaled by lambda); see docs


@dataclass(frozen=True)
class WeightSettings:
    """Fixed surrogate weights eta = (beta, lambda, alpha) and the frame port (for ``--method fixed``)."""

    beta: float = 1.0          # goal attraction
    lam: float = 10.0          # bulk / deformation
    alpha: float = 10.0        # barrier weight, the same for every obstacle
    mu: float = 4.0            # frame damping (gamma_o)
    sensor_S: float = 0.0      # sensor-cost weight (S = sensor_S * I); see docs/conventions.md
    goal_saturation: float = 1.5  # m; beyond it the goal energy grows linearly (Huber), see docs


@dataclass(frozen=True)
class SimSettings:
    """Episode simulation (termination rules of subsec:termination)."""

    tau: float = 0.03          # s, integration step
    n_max: int = 4000          # timeout in steps
    eps_goal: float = 0.1      # m
    stuck_window: int = 200    # steps
    eps_stuck: float = 0.02    # m moved over the window counts as stuck
    d_safe: float = 0.02       # m, a step with clearance below it is a barrier violation
    integrator: str = "symplectic_euler"   # or "leapfrog"
    window_half: float = 1.0   # m, half side of the sensing window W(q) (mapping ratio)
    wall_barrier: bool = True  # grl-snam: barriers on the (known) workspace walls, as large tangent discs


@dataclass(frozen=True)
class StageSettings:
    """Stage tiling and exit planning (tab:hyperparams, "Stage planning")."""

    width: float = 2.6         # m
    height: float = 2.0        # m
    overlap: float = 0.3       # overlap ratio of neighbouring tiles
    r_inflate: float = 0.1     # m, obstacle inflation defining the tube (paper: 0.05--0.4)
    h: float = 0.1             # m, planning grid cell
    bisections: int = 12       # widest-path threshold search steps


@dataclass(frozen=True)
class OnlineSettings:
    """The online GRL-SNAM loop (Algorithm online_grl_snam, eqs. impl:*); see docs/online.md for each choice."""

    T_y: int = 10              # sensor refresh (and stage update) period, steps
    T_f: int = 5               # frame-module rollout period and horizon, steps
    T_o: int = 1               # shape-module rollout horizon, steps (queried every step)
    adapt: bool = True         # False: the proposal is used as is (``--no-adapt``)
    k_alpha: int = 2           # nearest active obstacles whose alpha is adapted
    kappa_beta: float = 0.25   # per-head rates (kappa_beta, kappa_gamma, kappa_alpha) of tab:hyperparams ...
    kappa_mu: float = 0.05
    kappa_alpha: float = 0.4
    kappa_lam: float = 0.05    # ... and ours for lambda (the table has no lambda head): as slow as damping
    rho: float = 0.9           # EMA factor of the secant Jacobians J, P
    eps: float = 1e-4          # secant denominator regulariser
    min_step: float = 1e-6     # no secant update from a parameter change smaller than this (norm)
    J0: float = 0.05           # initial and least |dy/d(zeta/zeta_0)| of the sign-structured Jacobian (m or m/s)
    J_max: float = 1.0         # largest |dy/d(zeta/zeta_0)| the secant may learn
    lam_zeta: float = 1e-2     # Tikhonov weight of the weight update (per relative change)
    lam_prox: float = 1e-2     # proximal pull of the update towards the policy's proposal
    max_step: float = 0.25     # trust region: largest relative step of any parameter before kappa
    lam_u: float = 1e-5        # Tikhonov weight of the port update
    u_max: float = 1.0         # N, port box U = [-u_max, u_max]^2
    m_safe: float = 0.05       # m, clearance setpoint clr*
    eps_prog: float = 0.015    # m per step (0.5 m/s), progress setpoint towards the stage exit (two-sided)
    v_min: float = 0.2         # m/s, speed floor when clear of obstacles
    v_max: float = 0.8         # m/s, speed ceiling
    approach: float = 0.5      # m, final approach: progress and speed-floor setpoints shrink as dist / approach


@dataclass(frozen=True)
class Settings:
    """Everything a ring/point episode needs."""

    barrier: BarrierSettings = field(default_factory=BarrierSettings)
    ring: RingSettings = field(default_factory=RingSettings)
    weights: WeightSettings = field(default_factory=WeightSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    stages: StageSettings = field(default_factory=StageSettings)
    online: OnlineSettings = field(default_factory=OnlineSettings)


def _coerce(value: Any, target: type, name: str) -> Any:
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            pass
    if target is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if target is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if target is str and isinstance(value, str):
        return value
    if target is bool and isinstance(value, bool):
        return value
    raise InputError(name, f"expected {target.__name__}, got {value!r}")


def replace(obj: T, overrides: dict[str, Any], prefix: str = "") -> T:
    """Return ``obj`` with dotted ``overrides`` applied (``{"sim.tau": 0.02}``); unknown keys raise InputError."""
    by_name = {f.name: f for f in fields(obj)}
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    for key, value in overrides.items():
        head, _, rest = key.partition(".")
        if head not in by_name:
            raise InputError(prefix + head, f"unknown setting (known: {', '.join(by_name)})")
        if rest:
            nested.setdefault(head, {})[rest] = value
        elif dataclasses.is_dataclass(getattr(obj, head)):
            if not isinstance(value, dict):
                raise InputError(prefix + head, "expected a mapping of settings")
            nested.setdefault(head, {}).update(value)
        else:
            hint = type(getattr(obj, head))
            direct[head] = _coerce(value, hint, prefix + head)
    for head, sub in nested.items():
        direct[head] = replace(getattr(obj, head), sub, prefix + head + ".")
    return dataclasses.replace(obj, **direct)


def build(file: str | Path | None = None, overrides: list[str] | dict[str, Any] | None = None) -> Settings:
    """Settings from defaults, then a JSON/YAML ``file``, then ``key=value`` ``overrides``."""
    s = Settings()
    if file is not None:
        path = Path(file)
        if not path.is_file():
            raise InputError("config", f"no such file: {path}")
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = json.loads(text)
        s = replace(s, data)
    if overrides:
        if isinstance(overrides, dict):
            s = replace(s, overrides)
        else:
            kv = {}
            for item in overrides:
                key, eq, value = item.partition("=")
                if not eq:
                    raise InputError(item, "override must be key=value")
                kv[key.strip()] = value.strip()
            s = replace(s, kv)
    return s


def as_dict(obj: Any) -> dict[str, Any]:
    """Plain-dict view of a settings object (for metrics files and hashes)."""
    return dataclasses.asdict(obj)
