"""Command line: ``studio SUBCOMMAND ...`` (one sub-command per public function of :mod:`studio.pipeline`).

Errors of the :class:`~studio.errors.StudioError` family are printed as one message without a traceback.
Exit codes: :data:`studio.errors.EXIT_CODES`; each command's ``--help`` lists the codes it can return.
"""

from __future__ import annotations

import argparse
import re
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .errors import (
    EXIT_CHECK_FAILED,
    EXIT_CODES,
    EXIT_INFEASIBLE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USER_ERROR,
    ProblemError,
    StudioError,
    exit_code,
)

__all__ = ["main", "build_parser", "SUBCOMMANDS"]

#: the codes a command can return (check and identify design nothing; only certify and check check)
_CODES = {"run": (EXIT_OK, EXIT_USER_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED),
          "identify": (EXIT_OK, EXIT_USER_ERROR, EXIT_INTERRUPTED),
          "certify": (EXIT_OK, EXIT_CHECK_FAILED, EXIT_USER_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED),
          "check": (EXIT_OK, EXIT_CHECK_FAILED, EXIT_USER_ERROR, EXIT_INTERRUPTED),
          "export": (EXIT_OK, EXIT_USER_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED),
          "sweep": (EXIT_OK, EXIT_USER_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED),
          "assess": (EXIT_OK, EXIT_CHECK_FAILED, EXIT_USER_ERROR, EXIT_INTERRUPTED),
          "iterate": (EXIT_OK, EXIT_USER_ERROR, EXIT_INFEASIBLE, EXIT_INTERRUPTED)}


def epilog(command: str | None = None) -> str:
    """The exit codes of one command (all of them for None), in the words of :data:`studio.errors.EXIT_CODES`."""
    codes = _CODES[command] if command else tuple(EXIT_CODES)
    return (f"exit codes: {', '.join(f'{c} {EXIT_CODES[c]}' for c in codes)}. What the printed numbers mean: "
            f"README.md, section \"What the numbers mean\".")


def plain(text: str) -> str:
    """Docstring text as a terminal shows it: Sphinx roles and literals without their markup
    (``:mod:`studio.pipeline``` -> ``studio.pipeline``, ``:class:`~a.B``` -> ``B``, double backquotes -> one)."""
    text = re.sub(r":[a-z]+:`~[\w.]*?(\w+)`", r"\1", text)
    text = re.sub(r":[a-z]+:`([^`]+)`", r"\1", text)
    return text.replace("``", "`")


class _Parser(argparse.ArgumentParser):
    """An argument parser whose help never shows docstring markup (its sub-parsers are of the same class)."""

    def format_help(self) -> str:
        return plain(super().format_help())

    def format_usage(self) -> str:
        return plain(super().format_usage())

    def error(self, message: str):
        """Bad arguments: one line that names the command and the argument, exit 2 (not the usage block)."""
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _status(args):
    """A one-line status on stderr for long work (None with --quiet)."""
    if getattr(args, "quiet", False):
        return None

    def say(text):
        print(f"  ... {text}", file=sys.stderr, flush=True)

    return say


def _same_problem(path: Path, key: str, file_hash: str) -> bool:
    """Whether a JSON file of an output folder belongs to the problem with this file hash."""
    import json

    from .files import MIB, read_bytes

    try:  # a guarded read: the folder's entry may be anything (a FIFO would block a plain read)
        data = json.loads(read_bytes(path, what="output file", error=OSError, max_bytes=256 * MIB))
    except (OSError, ValueError, RecursionError):
        return False
    for k in key.split("."):
        data = data.get(k) if isinstance(data, dict) else None
    return data == file_hash


def _cmd_run(args) -> int:
    from .io.outdir import OutputFolder
    from .pipeline import run
    from .problem import load_problem
    from .report import vaf_table, write_results

    problem = load_problem(args.problem)
    out = Path(args.out) if args.out else Path("out") / problem.name
    cert = out / "certificate.json"
    report = not args.no_report
    # the honest headline needs the verifier wherever the problem has rig effects or a box of specimens
    verify = report or bool(problem.box) or problem.verify.has_rig_effects

    def keep(entry: Path) -> bool:  # a certificate of this very problem file stays beside the new run
        return entry.name == "certificate.json" and _same_problem(entry, "problem_hash", problem.file_hash)

    inputs = (*problem.input_files, ("the target file", args.target))
    with OutputFolder(out, keep=keep, inputs=inputs, force=args.force, command="run") as tmp:  # locked from here
        res = run(problem, target_file=args.target, verify=verify, baseline=report,
                  certificate=cert if (report and cert.is_file()) else None, progress=_status(args))
        write_results(res, tmp, report=report)
    print(vaf_table(res))
    print(f"\nwrote {out / 'results.json'}, the drive ({out / 'drive.csv'}, {out / 'drive.tim'}) and figures to "
          f"{out}/" + ("" if args.no_report else f"; report: {out / 'report.html'}"))
    return EXIT_OK


def _add_run(sub):
    p = sub.add_parser("run", help="design and verify one problem end to end, write results.json and figures",
                       epilog=epilog("run"))
    p.add_argument("problem", help="problem file (TOML), e.g. problems/quarter_car_paper.toml")
    p.add_argument("--out", help="output folder (default out/<problem name>)")
    p.add_argument("--target", help="measured target replacing the problem's target: CSV (header t,<outputs...>; "
                                    "units such as 'body_velocity [mm/s]' converted, ';' or tab separators with "
                                    "decimal commas, another sampling rate resampled to ts) or RPC III (.rsp, .tim; "
                                    "channels matched by name)")
    p.add_argument("--no-report", action="store_true",
                   help="skip report.html (box verification, drive-file iteration baseline, comfort metrics)")
    _add_force(p)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_run)


def _cmd_identify(args) -> int:
    from functools import partial

    from .figures import plot_validation
    from .io.identification import identification_text, write_identification
    from .pipeline import identify
    from .plant import builder_signal_unit

    def split(names):
        return [c for n in names for c in n.split(",") if c]  # "a,b" or "a b"

    from .problem import IdentificationSpec

    try:  # the options are keys of [identification]: the schema's ranges hold for them
        IdentificationSpec(order=args.order, horizon=args.horizon, blocking_zeros=tuple(args.blocking_zero or ()))
    except ProblemError as exc:
        raise ProblemError(f"--order, --horizon and --blocking-zero are the keys of [identification]: {exc}") from None
    from .io.outdir import OutputFolder

    folder = OutputFolder(args.out, inputs=(("the record", args.record), ("the validation record", args.validate)),
                          force=args.force, command="identify")
    say = _status(args)
    notes = []  # what the readers did to the records: said (unless --quiet) and kept in identification.json

    def note(text):
        notes.append(text)
        if say is not None:
            say(text)

    with folder as tmp:  # locked from here
        if say is not None:
            say(f"identifying a model of {args.record} (subspace method {args.method})")
        model, val = identify(
            args.record, inputs=split(args.inputs), outputs=split(args.outputs), ts=args.ts,
            validation=args.validate, order=args.order, horizon=args.horizon, method=args.method,
            feedthrough=args.feedthrough, blocking_zeros=tuple(args.blocking_zero or ()), progress=note,
        )
        info = write_identification(model, val, tmp, record=args.record, notes=notes, plot=partial(
            plot_validation, output_units=[builder_signal_unit(n) or "" for n in val.output_names],
            input_units=[builder_signal_unit(n) or "" for n in val.input_names]))
    print(identification_text(info))
    print(f"\nwrote model.npz, plant.toml, validation.png and identification.json to {args.out}/")
    return EXIT_OK


def _finite(text):
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def _add_identify(sub):
    p = sub.add_parser("identify", help="identify a discrete-time model (A, B, C, D) from a noise-run record "
                                         "(CSV or RPC III)", epilog=epilog("identify"))
    p.add_argument("record", help="noise-run record: CSV with header t,<inputs...>,<outputs...> (t in s, uniform "
                                  "steps) or RPC III (.rsp, .tim; channels by name, Ts from the header)")
    p.add_argument("--inputs", nargs="+", required=True, help="input (drive) column names")
    p.add_argument("--outputs", nargs="+", required=True, help="output (response) column names")
    p.add_argument("--ts", type=_finite, help="sampling time of the model in s (default: the record's step); a "
                                              "uniform record of another step is resampled to it")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--validate", help="second record for validation (default: hold out the last 25 %%)")
    p.add_argument("--order", type=int, help="model order (default: gap rule on the singular values)")
    p.add_argument("--horizon", type=int, help="block rows of the Hankel matrices (default 30)")
    p.add_argument("--method", default="moesp", choices=["moesp", "n4sid"],
                   help="subspace method: moesp (PO-MOESP, B and D fitted to the output error; default, the more "
                        "accurate on noisy records) or n4sid (N4SID state sequence; the cross-check)")
    p.add_argument("--feedthrough", default="auto", choices=["auto", "estimate", "zero"],
                   help="the direct feedthrough D: auto (estimated, and set to zero with B refitted when D u is "
                        "at most 1 %% of every output's RMS; default), estimate (keep the estimate) or zero "
                        "(impose D = 0; the method needs y = C x)")
    p.add_argument("--blocking-zero", type=_finite, action="append",
                   help="impose H(z) = 0 at this z (repeatable), e.g. 1 for velocity/acceleration outputs")
    _add_force(p)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_identify)


def _cmd_certify(args) -> int:
    from .io.outdir import OutputFolder
    from .pipeline import certify, check, checked_summary
    from .problem import load_problem
    from .report import update_certificate

    problem = load_problem(args.problem)
    out = Path(args.out) if args.out else Path("out") / problem.name
    same_run = _same_problem(out / "results.json", "provenance.problem_sha256", problem.file_hash)
    with OutputFolder(out, keep=lambda entry: same_run and entry.name != "certificate.json",
                      inputs=problem.input_files, force=args.force, command="certify") as tmp:  # locked from here
        cert = certify(problem, kinds=args.kinds, method=args.method, find_gamma=not args.no_gamma,
                       synthesize=args.synthesize, max_nodes=args.max_nodes, progress=_status(args))
        cert.to_json(tmp / "certificate.json")
        say = _status(args)
        if say is not None:
            say("re-checking the certificate without any solver")
        res = check(cert, problem=problem)  # every word printed below is the checker's (studio.certificate.LawResult)
        # into a run's folder: its report shows the checked certificate (the design is not re-run)
        updated = (update_certificate(out, tmp, checked_summary(cert, res, out / "certificate.json"))
                   if same_run else None)
    path = out / "certificate.json"

    top = [law for law in res.laws if "/" not in law.label]
    for law in top:
        print("\n".join(law.lines()))
        designs = [d for d in res.laws if d.label.startswith(law.label + "/")]
        if designs:
            print(f"\n{law.label}: designs compared on the same box (studio certify --synthesize)")
            for d in designs:
                print("\n".join("  " + line for line in d.lines()))
    print(f"\n{res.verdict}")
    took = "" if cert.total_time is None else f" ({cert.total_time:.1f} s)"
    print(f"wrote {path}{took}; what the words mean: README.md, 'What the numbers mean'")
    if updated is not None:
        print(f"updated the run's {updated} in {out}/ with the checked certificate")
    return EXIT_OK if res.valid else EXIT_CHECK_FAILED


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number of nodes (at least 1)")
    return v


CERTIFY_EPILOG = """\
what the verdicts say and what to try:
  certified strictly stable on the whole box   every plant of [parameters.box] is proven stable with the stated
                                               decay per step; gamma >= g: the box enlarged g times is proven too
  certified on the box scaled by g             only the box shrunk to g (< 1) about the nominal point is proven;
                                               the line "why:" says what stands in the way and "try:" what to do
                                               (narrow [parameters.box], --max-nodes, --method pdlf, --synthesize)
  not certified                                nothing is proven; "why:" and "try:" as above
"""


def _add_certify(sub):
    from .lmi import DEFAULT_MAX_NODES
    from .problem import CONTROLLER_KINDS

    p = sub.add_parser("certify", help="certify the controllers over the parameter box, write certificate.json",
                       epilog=CERTIFY_EPILOG + "\n" + textwrap.fill(epilog("certify"), 110),
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", help="output folder (default out/<problem name>)")
    p.add_argument("--kinds", nargs="+", choices=list(CONTROLLER_KINDS), help="controllers (default all)")
    p.add_argument("--method", choices=["pdlf", "qs"], default="pdlf",
                   help="the Lyapunov function the proof looks for: pdlf, one Lyapunov matrix per node of the cover "
                        "(parameter-dependent, less conservative; the default), or qs, one matrix for the whole box "
                        "(quadratic stability: fewer unknowns, faster, proves less)")
    p.add_argument("--max-nodes", type=_positive_int, default=DEFAULT_MAX_NODES, metavar="N",
                   help=f"node budget of the cover: the refinement of the grid over the box stops before it needs "
                        f"more than N nodes per law (default {DEFAULT_MAX_NODES}). More nodes: smaller remainder "
                        f"bounds, so a proof that failed may hold; each node adds one LMI block, so it takes longer")
    p.add_argument("--no-gamma", action="store_true",
                   help="skip the parameter-margin search (the largest box scaled about the nominal point that is "
                        "certified)")
    p.add_argument("--synthesize", action="store_true",
                   help="also synthesise S, Phi, L by LMIs and certify the hand-picked, pole-placement and "
                        "synthesised designs side by side (slower)")
    _add_force(p)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_certify)


def _cmd_check(args) -> int:
    from .pipeline import check

    res = check(args.certificate, rebuild=False if args.no_rebuild else None)
    print(res.summary())
    return EXIT_OK if res.valid else EXIT_CHECK_FAILED


def _add_check(sub):
    p = sub.add_parser("check", help="re-verify a certificate without any solver, against the problem file it names "
                                     "(exit 0 valid, 1 invalid, 2 unreadable)", epilog=epilog("check"))
    p.add_argument("certificate", help="certificate.json written by `studio certify`")
    p.add_argument("--no-rebuild", action="store_true",
                   help="check the stored data only: the plant is NOT re-derived from the problem file (which then "
                        "need not exist), and the verdict is about the stored data only")
    p.set_defaults(func=_cmd_check)


def _cmd_export(args) -> int:
    from .io.outdir import OutputFolder
    from .pipeline import export
    from .problem import load_problem

    problem = load_problem(args.problem)
    out = Path(args.out) if args.out else Path("out") / problem.name / "export"
    with OutputFolder(out, inputs=problem.input_files, force=args.force, command="export") as tmp:
        written = export(problem, tmp, kinds=args.kinds, progress=_status(args))
    for kind, ex in written.items():
        folder = out / kind
        print(f"{kind:8s} {folder}/: controller.json, {', '.join(p.name for p in ex.sources)}; build the replay "
              f"with: cc -O2 -o replay {folder}/*.c -lm && ./replay < e.txt")
    return EXIT_OK


def _add_export(sub):
    from .problem import CONTROLLER_KINDS

    p = sub.add_parser("export", help="write each law as a discrete state space (JSON) and C code of one step "
                                      "(CasADi), with a replay program", epilog=epilog("export"))
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--out", help="output folder (default out/<problem name>/export); one sub-folder per law")
    p.add_argument("--kinds", nargs="+", choices=list(CONTROLLER_KINDS), help="laws (default all of the problem)")
    _add_force(p)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_export)


def _cmd_assess(args) -> int:
    from .pipeline import assess
    from .problem import load_problem

    problem = load_problem(args.problem)
    result, _, _ = assess(problem, args.response, target_file=args.target)
    print(f"{problem.name}: {args.response} against the target")
    print(result.table())
    return EXIT_OK if result.passed else EXIT_CHECK_FAILED


def _add_assess(sub):
    p = sub.add_parser("assess", help="judge a measured response by the acceptance criteria of [acceptance] (exit 0 "
                                      "accepted, 1 not accepted, 2 bad input)", epilog=epilog("assess"))
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--response", required=True, help="measured response: CSV (header t,<outputs...>) or RPC III")
    p.add_argument("--target", help="the target the run replicated (default: the problem's [target])")
    p.set_defaults(func=_cmd_assess)


def _cmd_iterate(args) -> int:
    from .io.outdir import OutputFolder
    from .pipeline import iterate
    from .problem import load_problem
    from .report import iteration_text, write_iteration

    problem = load_problem(args.problem)
    prev = Path(args.previous)
    inputs = (*problem.input_files, ("the target file", args.target), ("the response", args.response),
              ("the previous run's drive", prev / "drive.csv"), ("the previous run's results", prev / "results.json"))
    with OutputFolder(args.out, inputs=inputs, force=args.force, command="iterate") as tmp:  # locked from here
        it = iterate(problem, prev, args.response, law=args.law, target_file=args.target, progress=_status(args))
        write_iteration(it, tmp)
    print(iteration_text(it))
    print(f"\nwrote the drive of run {it.index + 1} ({Path(args.out) / 'drive.csv'}, {Path(args.out) / 'drive.tim'}), "
          f"predicted_response.csv, iteration.png and results.json to {args.out}/")
    return EXIT_OK


def _add_iterate(sub):
    from .problem import CONTROLLER_KINDS

    p = sub.add_parser("iterate", help="the next feed-forward drive from a run's measured response (norm-optimal "
                                       "learning on the closed loop; the controller is unchanged)",
                       epilog=epilog("iterate"))
    p.add_argument("problem", help="problem file (TOML)")
    p.add_argument("--previous", required=True, help="output folder of `studio run` or of an earlier `studio "
                                                     "iterate` (its drive.csv was played)")
    p.add_argument("--response", required=True, help="response measured while that drive was played: CSV (header "
                                                     "t,<outputs...>) or RPC III")
    p.add_argument("--law", choices=list(CONTROLLER_KINDS), help="the law in the loop during that run (default: "
                   "the one the previous folder names: its iteration's law, else the run's best certified law)")
    p.add_argument("--target", help="the target of the run when it was not the problem's [target]")
    p.add_argument("--out", required=True, help="output folder of the next drive")
    _add_force(p)
    p.add_argument("--quiet", action="store_true", help="no status lines on stderr")
    p.set_defaults(func=_cmd_iterate)


def _add_force(p):
    """``--force`` of every command that writes a folder (see :mod:`studio.io.outdir`)."""
    p.add_argument("--force", action="store_true",
                   help="replace --out even if it holds files studio did not write (they are deleted with it)")


def _add_sweep(sub):
    from .sweep import add_parser

    add_parser(sub, epilog=epilog("sweep"))


#: (name, function adding the sub-parser). Further sub-commands register here.
SUBCOMMANDS = [("run", _add_run), ("identify", _add_identify), ("certify", _add_certify), ("check", _add_check),
               ("export", _add_export), ("sweep", _add_sweep), ("assess", _add_assess),
               ("iterate", _add_iterate)]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="studio", description=__doc__.splitlines()[0], epilog=textwrap.fill(epilog(), 110),
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"studio {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for _, add in SUBCOMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:  # building the parser imports the sweep's modules (numpy, matplotlib): Ctrl-C there is handled too
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        print("studio: interrupted while starting; nothing was done", file=sys.stderr)
        return EXIT_INTERRUPTED
    try:
        return int(args.func(args))
    except StudioError as exc:
        print(f"studio {args.command}: error: {exc}", file=sys.stderr)
        return exit_code(exc)
    except KeyboardInterrupt:
        print(f"studio {args.command}: interrupted; nothing new was published", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of the output went away (e.g. `| head`): the work itself is done
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
