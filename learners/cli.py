"""The ``ocp-snam train`` command: this package's entry point ``learners`` of the group ``ocp_snam.commands``
(:func:`register`; the CLI frame is :mod:`ocp_snam.cli`)."""

from __future__ import annotations

from pathlib import Path

from ocp_snam.errors import InputError


def train_command(args) -> int:
    """``train``: exit 0 when the steps are done (a rerun on the same folder resumes), 2 on bad input."""
    from ocp_snam.cli import prepare_out_dir, settings_of

    from .train import train

    settings = settings_of(args, {"learner.steps": args.steps})
    refs = Path(args.refs)
    if not refs.is_file():
        raise InputError("--refs", f"{refs} is not a file")
    out = prepare_out_dir(args.out)
    ckpt = train(refs, out, settings, seed=args.seed)
    print(f"wrote {ckpt} ({settings.learner.steps} steps; metrics.csv, curves.png beside it)")
    return 0


def register(sub) -> None:
    """Add ``train`` to the ``ocp-snam`` parser's ``sub``."""
    from ocp_snam.cli import add_settings_args

    p = sub.add_parser("train", help="train the navigator g_xi on a reference dataset (resumes in --out)")
    p.add_argument("--refs", required=True, help="reference HDF5 file (references generate)")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, metrics.csv, curves.png")
    p.add_argument("--steps", type=int, default=None, help="gradient steps (learner.steps)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initialisation, the split and every draw")
    add_settings_args(p)
    p.set_defaults(func=train_command)
