"""``feedbackopt reproduce``: rerun a paper's numerical study and write its figures and tables."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

#: study name -> one-line description
STUDIES = {
    "haberle2021": "Häberle et al. (2021), section V: Figs. 2 and 3, summary and claims",
    "robustness": "the new and the saddle-point scheme with a wrong sensitivity (issue 20)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the arguments of ``feedbackopt reproduce`` to ``parser``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``reproduce`` subcommand's parser: it gets the study name, ``--out``,
        ``--tuning``, ``--quick`` and ``--quiet``.
    """
    parser.add_argument("study", choices=sorted(STUDIES),
                        help="; ".join(f"{k}: {v}" for k, v in STUDIES.items()))
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="folder for the figures and tables (created if missing)")
    parser.add_argument("--tuning", action="store_true",
                        help="also sweep the tuning parameters and write tuning.png")
    parser.add_argument("--quick", action="store_true",
                        help="a reduced set of runs (for a smoke test)")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar and no report")


def run(args: argparse.Namespace) -> int:
    """Run the chosen study; print where the files went and the measured claims.

    The command line is the one place that prints: the study itself
    (:func:`feedbackopt.reproduce.haberle2021.run_study`) returns what it wrote and found.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of :func:`add_arguments`: ``study``, ``out`` (a folder,
        checked before the run), ``tuning``, ``quick`` and ``quiet`` (no progress bar and
        no report).

    Returns
    -------
    int
        The exit status, 0.

    Raises
    ------
    InvalidArgumentError
        If ``--out`` cannot be a folder to write to (named as ``--out``).
    """
    import matplotlib

    from ..cli import check_output_dir

    check_output_dir(args.out, flag="--out")  # before the run, not after it
    matplotlib.use("Agg")
    if args.study == "robustness":
        return _run_robustness(args)
    from .haberle2021 import run_study

    if not args.quiet:
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s: %(message)s")
    out = run_study(args.out, quick=args.quick, tuning=args.tuning, progress=not args.quiet)
    if not args.quiet:
        print(f"wrote {len(out['files'])} files to {args.out} in {out['elapsed_s']:.1f} s:")
        for name in sorted(out["files"]):
            print(f"  {name}")
        print("runs:")
        for _, row in out["summary"].iterrows():
            params = f"alpha={row['alpha']:g}"
            if row["method"] == "saddle point":
                params += f", gamma={row['gamma']:g}, rho={row['rho']:g}"
            its = row["iterations_to_1e-6_gap"]
            its_text = "never" if its is None or str(its) == "<NA>" else f"{int(its)}"
            print(f"  {row['method']:<12} {params:<30} u0={row['u0']:<12} u={row['u_final']:<22} "
                  f"gap={row['gap_final']:.1e}  iters(1e-6)={its_text:<6} "
                  f"max viol={row['max_transient_violation']:.2e}  {row['status']}")
        print("claims:")
        for claim in out["claims"]:
            print(f"  [{claim.verdict}] {claim.claim}")
    sys.stdout.flush()
    return 0


def _run_robustness(args: argparse.Namespace) -> int:
    """``feedbackopt reproduce robustness``: the wrong-sensitivity study; one line per verdict."""
    from .robustness import run_study as run_robustness

    cmd = "feedbackopt reproduce robustness --out DIR" + (" --quick" if args.quick else "")
    out = run_robustness(args.out, quick=args.quick, command=cmd)
    if not args.quiet:
        print(f"wrote {len(out['files'])} files to {args.out} in {out['elapsed_s']:.1f} s: "
              + ", ".join(sorted(out["files"])))
    sys.stdout.flush()
    return 0
