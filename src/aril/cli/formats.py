"""``aril export``: a demonstration dataset in another library's format (Minari).

The way back is ``aril collect --from-minari NAME --out FILE`` (:mod:`aril.cli.demos`).
"""

from __future__ import annotations

import argparse

from aril.data.demos import DemoDataset

FORMATS = ("minari",)
"""Formats ``aril export`` writes."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the export command."""
    p = sub.add_parser(
        "export",
        help="write a demonstration dataset as a Minari dataset",
        description="Write an aril demonstration file as a new dataset in Minari's local "
        "root ($MINARI_DATASETS_PATH, else ~/.minari/datasets). Read it back with "
        "`aril collect --from-minari NAME --out FILE`.",
    )
    p.add_argument("--demos", required=True, help="dataset .npz written by `aril collect`")
    p.add_argument("--format", choices=FORMATS, required=True, help="output format")
    p.add_argument(
        "--name",
        required=True,
        metavar="NAMESPACE/NAME-vN",
        help="id of the new Minari dataset, e.g. aril/pick_and_place-expert-v0 (the "
        "namespace is optional); an existing id is refused",
    )
    p.add_argument("--author", help="Minari metadata: author")
    p.add_argument("--author-email", help="Minari metadata: author e-mail")
    p.add_argument("--code-permalink", help="Minari metadata: link to the code that made it")
    p.add_argument("--description", help="Minari metadata: description (default: generated)")
    p.set_defaults(handler=_export)


def _export(args: argparse.Namespace) -> int:
    # Minari (and h5py) load only for the command that writes a dataset.
    from aril.data.minari import check_dataset_id, export_minari

    check_dataset_id(args.name)  # before reading the demonstrations, which can be large
    ds = DemoDataset.load(args.demos)
    path = export_minari(
        ds,
        args.name,
        author=args.author,
        author_email=args.author_email,
        code_permalink=args.code_permalink,
        description=args.description,
    )
    print(
        f"wrote {len(ds)} {ds.task} demonstrations ({ds.n_transitions} transitions) as "
        f"Minari dataset {args.name} to {path}"
    )
    return 0
