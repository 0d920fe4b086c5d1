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


def _source_and_snapshots(args) -> tuple[str, list[int]]:
    """The train scenes (ring) or maps (dungeon) folder of an ``rl`` command, and its ``--snapshots`` counts."""
    from ocp_snam.cli import positive

    flag, source = ("--scenes", args.scenes) if args.task == "ring" else ("--maps", args.maps)
    if source is None or not Path(source).exists():
        raise InputError(flag, f"is required for --task {args.task} and must exist, got {source}")
    try:
        snaps = [int(k) for k in args.snapshots.split(",") if k.strip()] if args.snapshots else []
    except ValueError:
        raise InputError("--snapshots", f"expected comma-separated step counts, got {args.snapshots!r}") from None
    for k in snaps:
        positive(k, "--snapshots", integer=True, minimum=1)
    return source, snaps


def rl_train_command(args) -> int:
    """``rl train``: one deep-RL baseline run (learners.rl.train); exit 0 when its steps are done (a rerun on the
    same folder resumes), 2 on bad input."""
    from ocp_snam.cli import positive, prepare_out_dir, settings_of

    from .rl.train import train_rl

    positive(args.steps, "--steps", integer=True, minimum=1)
    positive(args.envs, "--envs", integer=True, minimum=1)
    positive(args.seed, "--seed", integer=True, minimum=0)
    positive(args.checkpoint_every, "--checkpoint-every", integer=True, minimum=1)
    source, snaps = _source_and_snapshots(args)
    settings = settings_of(args)
    out = prepare_out_dir(args.out)
    try:
        model = train_rl(args.task, args.algo, args.param, args.regime, source, out, args.steps, seed=args.seed,
                         n_envs=args.envs, checkpoint_every=args.checkpoint_every, settings=settings,
                         snapshots=snaps, encoder=args.encoder)
    except ValueError as e:
        raise InputError("--out", str(e)) from None
    print(f"wrote {model} ({args.steps} environment steps; progress.csv, curves.png beside it)")
    return 0


def rl_regress_command(args) -> int:
    """``rl regress``: the velocity regression on a reference file (learners.rl.regression); exit 0 when its
    steps are done (a rerun on the same folder resumes), 2 on bad input."""
    from ocp_snam.cli import positive, prepare_out_dir, settings_of

    from .rl.regression import train_regression

    positive(args.steps, "--steps", integer=True, minimum=1)
    positive(args.seed, "--seed", integer=True, minimum=0)
    refs = Path(args.refs)
    if not refs.is_file():
        raise InputError("--refs", f"{refs} is not a file")
    source, snaps = _source_and_snapshots(args)
    settings = settings_of(args)
    out = prepare_out_dir(args.out)
    try:
        model = train_regression(args.task, refs, source, out, args.steps, seed=args.seed, settings=settings,
                                 snapshots=snaps)
    except ValueError as e:
        raise InputError("--out", str(e)) from None
    print(f"wrote {model} ({args.steps} gradient steps; progress.csv, curves.png beside it)")
    return 0


def register(sub) -> None:
    """Add ``train`` and ``rl train`` to the ``ocp-snam`` parser's ``sub``."""
    from ocp_snam.cli import add_settings_args

    p = sub.add_parser("train", help="train the navigator g_xi on a reference dataset (resumes in --out)")
    p.add_argument("--refs", required=True, help="reference HDF5 file (references generate)")
    p.add_argument("--out", required=True, help="output folder: checkpoint.pt, metrics.csv, curves.png")
    p.add_argument("--steps", type=int, default=None, help="gradient steps (learner.steps)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initialisation, the split and every draw")
    add_settings_args(p)
    p.set_defaults(func=train_command)

    p = sub.add_parser("rl", help="the deep-RL baselines (the [rl] extra; docs/rl.md)")
    rsub = p.add_subparsers(dest="rl_command", required=True)
    r = rsub.add_parser("train", help="train PPO, SAC or TRPO on a task's train split (resumes in --out)")
    r.add_argument("--task", choices=("ring", "dungeon"), required=True)
    r.add_argument("--algo", choices=("ppo", "sac", "trpo"), required=True)
    r.add_argument("--param", choices=("kin", "dyn", "coef"), required=True)
    r.add_argument("--regime", choices=("stagewise", "full"), default="stagewise")
    r.add_argument("--maps", default=None, help="dungeon: a folder of train map PNGs")
    r.add_argument("--scenes", default=None, help="ring: a folder of train scene files (scenes generate)")
    r.add_argument("--steps", type=int, required=True, help="environment steps in all")
    r.add_argument("--envs", type=int, default=1, help="vectorised environments (subprocesses when > 1)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--checkpoint-every", type=int, default=10_000, help="environment steps between checkpoints")
    r.add_argument("--encoder", choices=("set", "mlp"), default="set",
                   help="observation encoder: the learner's set encoder (default, as the paper) or an MLP")
    r.add_argument("--snapshots", default=None, help="comma-separated step counts at which to keep the model "
                                                     "(snapshots/model_K.zip: the learning curves' points)")
    r.add_argument("--out", required=True)
    add_settings_args(r)
    r.set_defaults(func=rl_train_command)

    r = rsub.add_parser("regress", help="the velocity regression (the Kin action fitted to a reference file's "
                                        "velocities; run as --method vreg-kin; resumes in --out)")
    r.add_argument("--task", choices=("ring", "dungeon"), required=True)
    r.add_argument("--refs", required=True, help="reference HDF5 file (references generate) of the task")
    r.add_argument("--maps", default=None, help="dungeon: the folder of train map PNGs")
    r.add_argument("--scenes", default=None, help="ring: the folder of train scene files")
    r.add_argument("--steps", type=int, required=True, help="gradient steps in all")
    r.add_argument("--seed", type=int, default=0, help="seed of the initialisation, the split and the batches")
    r.add_argument("--snapshots", default=None, help="comma-separated gradient step counts at which to keep the "
                                                     "model (snapshots/model_K.zip)")
    r.add_argument("--out", required=True)
    add_settings_args(r)
    r.set_defaults(func=rl_regress_command)
