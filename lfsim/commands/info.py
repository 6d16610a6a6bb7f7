"""``lfsim info STORE`` (a summary) and ``lfsim verify STORE`` (every chunk read and checked)."""

from __future__ import annotations

import json

from ..errors import LfsimError


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="summarise a store")
    p.add_argument("store")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=run_info)
    p = sub.add_parser("verify", help="read every chunk of a store and check its checksums",
                       description="Parse every metadata document, read every chunk of the "
                       "OME-Zarr pyramid and of the brick arrays, and list everything damaged.")
    p.add_argument("store")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(run=run_verify)


def run_info(args) -> None:
    from ..store.info import format_summary, store_summary

    s = store_summary(args.store)
    print(json.dumps(s, indent=1) if args.json else format_summary(s))


def run_verify(args) -> None:
    from ..store.reader import BrickStore

    store = BrickStore(args.store, check_documents=False)   # verify reports each document
    report = store.verify(raise_on_problem=False)
    if args.json:
        print(json.dumps({"store": args.store, "ok": report.ok, "documents": report.documents,
                          "chunks": report.chunks, "bricks": report.bricks,
                          "problems": report.problems,
                          "content_digest": report.content_digest}, indent=1))
    else:
        print(f"{args.store}: read {report.summary()}")
        for line in report.problems[:50]:
            print(f"  {line}")
        if len(report.problems) > 50:
            print(f"  ... and {len(report.problems) - 50} more")
    if not report.ok:
        raise LfsimError(f"{args.store}: {len(report.problems)} problems (listed above), the first: "
                         f"{report.problems[0]}; rebuild the store")
    if not args.json:
        print(f"{args.store}: all intact, content digest {report.content_digest[:16]}…")
