"""Command line: ``studio SUBCOMMAND ...`` (one sub-command per public pipeline function).

Errors of the :class:`~studio.errors.StudioError` family are printed as one message without a traceback.
Exit codes: 0 success, 1 a check that ran and failed (e.g. ``studio check`` on an invalid certificate),
2 bad input (problem file, target, options).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import EXIT_OK, EXIT_USER_ERROR, StudioError

__all__ = ["main", "build_parser", "SUBCOMMANDS"]


def _cmd_run(args) -> int:
    from .pipeline import run
    from .problem import load_problem
    from .report import vaf_table, write_results

    problem = load_problem(args.problem)
    res = run(problem, target_csv=args.target)
    out = Path(args.out) if args.out else Path("out") / problem.name
    write_results(res, out, report=not args.no_report)
    print(vaf_table(res))
    print(f"\nwrote {out / 'results.json'} and figures to {out}/"
          + ("" if args.no_report else f"; report: {out / 'report.html'}"))
    return EXIT_OK


def _add_run(sub):
    p = sub.add_parser("run", help="design and verify one problem end to end, write results.json and figures")
    p.add_argument("problem", help="problem file (TOML), e.g. problems/quarter_car_paper.toml")
    p.add_argument("--out", help="output folder (default out/<problem name>)")
    p.add_argument("--target", help="measured target CSV (header t,<outputs...>) replacing the problem's target")
    p.add_argument("--no-report", action="store_true",
                   help="skip report.html (box verification, drive-file iteration baseline, comfort metrics)")
    p.set_defaults(func=_cmd_run)


def _cmd_identify(args) -> int:
    from .identify import identification_text, identify_record, write_identification

    split = lambda names: [c for n in names for c in n.split(",") if c]  # noqa: E731  "a,b" or "a b"
    model, val = identify_record(
        args.record, inputs=split(args.inputs), outputs=split(args.outputs), ts=args.ts, validation=args.validate,
        order=args.order, horizon=args.horizon, method=args.method, feedthrough=args.feedthrough,
        blocking_zeros=tuple(args.blocking_zero or ()),
    )
    info = write_identification(model, val, args.out, record=args.record)
    print(identification_text(info))
    print(f"\nwrote model.npz, plant.toml, validation.png and identification.json to {args.out}/")
    return EXIT_OK


def _add_identify(sub):
    p = sub.add_parser("identify", help="identify a discrete-time model (A, B, C, D) from a noise-run record (CSV)")
    p.add_argument("record", help="CSV with header t,<inputs...>,<outputs...> (t in s, uniform steps)")
    p.add_argument("--inputs", nargs="+", required=True, help="input (drive) column names")
    p.add_argument("--outputs", nargs="+", required=True, help="output (response) column names")
    p.add_argument("--ts", type=float, help="sampling time in s (default: from the t column; checked)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--validate", help="second record for validation (default: hold out the last 25 %%)")
    p.add_argument("--order", type=int, help="model order (default: gap rule on the singular values)")
    p.add_argument("--horizon", type=int, help="block rows of the Hankel matrices (default 30)")
    p.add_argument("--method", default="moesp", choices=["moesp", "n4sid"])
    p.add_argument("--feedthrough", default="auto", choices=["auto", "estimate", "zero"])
    p.add_argument("--blocking-zero", type=float, action="append",
                   help="impose H(z) = 0 at this z (repeatable), e.g. 1 for velocity/acceleration outputs")
    p.set_defaults(func=_cmd_identify)


def _cmd_certify(args) -> int:
    from .certificate import Certificate
    from .lmi.certify import certify_problem
    from .problem import load_problem

    problem = load_problem(args.problem)
    cert = certify_problem(problem, kinds=args.kinds, method=args.method, find_gamma=not args.no_gamma)
    if args.synthesize:
        from .lmi.synthesis import add_designs

        cert = add_designs(cert, problem, kinds=args.kinds, method=args.method, find_gamma=not args.no_gamma)
    out = Path(args.out) if args.out else Path("out") / problem.name
    path = Certificate(cert).to_json(out / "certificate.json")

    def fmt(e):
        rate = "-" if e.get("rate") is None else f"{e['rate']:.6f}"
        crate = "" if e.get("complement_rate") is None else f" (complement of z=1: {e['complement_rate']:.6f})"
        capped = ">=" if (e.get("gamma_search") or {}).get("capped") else ""
        gamma = "-" if e.get("gamma") is None else f"{capped}{e['gamma']:.4g}"
        return f"strict={str(e.get('strict')):5s} rate={rate}{crate} gamma={gamma}"

    for kind, e in cert["controllers"].items():
        print(f"{kind:8s} {fmt(e)}")
        for name, d in (e.get("designs") or {}).items():
            if isinstance(d, dict) and "controller" in d:
                c = d["controller"]
                L = "" if c.get("L") is None else f" L={[round(x[0], 4) for x in c['L']]}"
                print(f"    {name:15s} {fmt(d)}  S={[round(x, 5) for x in c['S'][0]]} Phi={c['Phi'][0][0]:g}{L}")
            elif isinstance(d, dict) and "note" in d:
                print(f"    {name:15s} {d['note']}")
    print(f"\nwrote {path} ({cert['timing']['total']:.1f} s)")
    return EXIT_OK


def _add_certify(sub):
    p = sub.add_parser("certify", help="certify the controllers over the parameter box, write certificate.json")
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", help="output folder (default out/<problem name>)")
    p.add_argument("--kinds", nargs="+", choices=["smc", "smc_de", "smc_seo"], help="controllers (default all)")
    p.add_argument("--method", choices=["pdlf", "qs"], default="pdlf", help="Lyapunov certificate (default pdlf)")
    p.add_argument("--no-gamma", action="store_true", help="skip the parameter-margin search")
    p.add_argument("--synthesize", action="store_true",
                   help="also synthesise S, Phi, L by LMIs and certify the hand-picked, pole-placement and "
                        "synthesised designs side by side (slower)")
    p.set_defaults(func=_cmd_certify)


def _cmd_check(args) -> int:
    from .certificate import check

    res = check(args.certificate, rebuild=False if args.no_rebuild else None)
    print(res.summary())
    return 0 if res.valid else 1  # EXIT_OK / EXIT_CHECK_FAILED


def _add_check(sub):
    p = sub.add_parser("check", help="re-verify a certificate without any solver (exit 0 valid, 1 invalid)")
    p.add_argument("certificate", help="certificate.json written by `studio certify`")
    p.add_argument("--no-rebuild", action="store_true", help="do not re-derive the plant from the problem file")
    p.set_defaults(func=_cmd_check)


def _add_sweep(sub):
    from .sweep import add_parser

    add_parser(sub)


#: (name, function adding the sub-parser). Further sub-commands register here.
SUBCOMMANDS = [("run", _add_run), ("identify", _add_identify), ("certify", _add_certify), ("check", _add_check),
               ("sweep", _add_sweep)]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="studio", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for _, add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except StudioError as exc:
        print(f"studio {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR


if __name__ == "__main__":
    sys.exit(main())
