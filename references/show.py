"""``ocp-snam references show FILE [ID]``: a dataset's problem card and one problem's diagnostics, for a person.

It reads the file and prints; it does not verify it (``references check`` does). Without ``ID`` the first
certified problem is shown.
"""

from __future__ import annotations

import json
import textwrap

import numpy as np

from .card import read_card

WIDTH = 100            # characters per printed line
ACTIVE_TOL = 1e-6      # m: a hard constraint with c below this is counted as active (IPOPT's feasibility ~1e-8)


def _wrap(key: str, value, indent: int = 2) -> list[str]:
    pad = " " * indent
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return textwrap.wrap(f"{key}: {text}", WIDTH, initial_indent=pad, subsequent_indent=pad + "    ") or [pad + key]


def card_lines(card: dict | None) -> list[str]:
    """The card as indented ``key: value`` lines, section by section (a note when the file has none)."""
    if card is None:
        return ["problem card: none (a schema version 1 file; regenerate it to get one)"]
    out = [f"problem card (version {card.get('card_version')})"]
    for key in ("what", "constants", "data_vector", "variables", "dynamics", "cost", "constraints",
                "constraint_nodes", "boundary", "relaxation", "multipliers", "stationarity", "feasibility", "solver",
                "robots"):
        if key not in card:
            continue
        val = card[key]
        if key == "robots":
            for kind, rob in val.items():
                out.append(f"  robot {kind}:")
                for k, v in rob.items():
                    out += _wrap(k, v, 4)
        elif isinstance(val, dict) and key != "constants":
            out.append(f"  {key}:")
            for k, v in val.items():
                out += _wrap(k, v, 4)
        elif isinstance(val, list):
            out.append(f"  {key}:")
            out += [ln for v in val for ln in textwrap.wrap(v, WIDTH, initial_indent="    - ",
                                                             subsequent_indent="      ")]
        else:
            out += _wrap(key, val)
    return out


def _row(f, pid: str) -> dict:
    tab = f["diagnostics"][()]
    for r in tab:
        if bytes(r["id"]).decode() == pid:
            return {n: r[n].item() for n in tab.dtype.names if n != "id"}
    return {}


def problem_lines(f, pid: str) -> list[str]:
    """One problem of the open file ``f``: its data, its two solutions and its diagnostics."""
    if pid in f["failed"]:
        a = dict(f["failed"][pid].attrs)
        return [f"failed {pid}: " + ", ".join(f"{k}={v}" for k, v in sorted(a.items()) if k != "content_hash")]
    g = f["problems"][pid]
    a, row = dict(g.attrs), _row(f, pid)
    p = np.asarray(g["p"])
    x = np.asarray(g["hard/x"])
    nx = x.shape[1]
    obs = p[nx + 7:].reshape(-1, 3)
    real = obs[obs[:, 2] > 0]
    out = [f"problem {pid} (scene {a.get('scene')}, {a.get('kind')}, r = {p[nx + 2]:g} m)",
           f"  start {np.round(p[:nx], 4).tolist()}  target {np.round(p[nx:nx + 2], 4).tolist()}  box "
           f"{np.round(p[nx + 3:nx + 7], 3).tolist()}  obstacles {len(real)} (+{len(obs) - len(real)} padding)"]
    for part in ("hard", "relax"):
        c, nu = np.asarray(g[f"{part}/c"]), np.asarray(g[f"{part}/nu"])
        line = (f"{part}: cost {row.get(f'cost_{part}', float('nan')):.10g}, IPOPT {a.get(f'status_{part}')} in "
                f"{row.get(f'iterations_{part}', '?')} iterations, min c {c.min():.2e}, total multiplier mass "
                f"{nu.sum():.6g}")
        if part == "hard":
            act = c <= ACTIVE_TOL
            line += f", {int(act.any(axis=1).sum())} nodes in contact ({int(act.sum())} active rows)"
        out += textwrap.wrap(line, WIDTH, initial_indent="  ", subsequent_indent="      ")
        if f"{part}/nu_x0" in g:
            out.append(f"      nu_x0 {np.round(np.asarray(g[f'{part}/nu_x0']), 6).tolist()}  nu_xf "
                       f"{np.round(np.asarray(g[f'{part}/nu_xf']), 6).tolist()}")
    if nx > 2:
        out.append(f"  shape: min {x[:, 2:].min():.4f} (hard path)")
    diag = {k: v for k, v in row.items() if k.startswith(("hard_", "relax_", "pmp_", "gram_"))
            or k in ("segment_clearance", "rel_residual", "n_identifiable")}
    out.append("  diagnostics:")
    items = [f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in sorted(diag.items())]
    out += textwrap.wrap(", ".join(items), WIDTH, initial_indent="    ", subsequent_indent="    ")
    names = json.loads(a.get("identify_names", "[]"))
    eta = np.asarray(g["identify/eta"])
    out += textwrap.wrap("surrogate weights: " + ", ".join(f"{n} {v:.3g}" for n, v in zip(names, eta)), WIDTH,
                         initial_indent="  ", subsequent_indent="    ")
    return out


def show(path, pid: str | None = None) -> str:
    """The text ``references show`` prints: the file's summary, its card and problem ``pid`` (default: the first
    certified one). KeyError naming the known ids when ``pid`` is in neither /problems nor /failed."""
    import h5py

    with h5py.File(path, "r") as f:
        card = read_card(f.attrs)
        ids = sorted(f["problems"])
        fids = sorted(f["failed"])
        head = [f"{path}: schema version {f.attrs.get('schema_version')}, {len(ids)} certified, {len(fids)} failed, "
                f"config {str(f.attrs.get('config_hash', '?'))[:12]}, content {str(f.attrs.get('content_hash', '?'))[:12]}"]
        if pid is None:
            if not ids:
                return "\n".join(head + card_lines(card) + ["no certified problem to show"])
            pid, note = ids[0], f"(the first of {len(ids)}; pass an id to choose)"
        else:
            note = ""
            if pid not in f["problems"] and pid not in f["failed"]:
                known = ids[:5] + fids[:3]
                raise KeyError(f"no problem {pid!r} in {path}; ids look like {', '.join(known)}")
        return "\n".join(head + card_lines(card) + [""] + problem_lines(f, pid) + ([note] if note else []))
