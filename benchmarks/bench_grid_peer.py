"""Side by side, in one run: feedbackopt.grid against grid-feedback-optimizer on lv_97bus.

The peer (PyPI package ``grid-feedback-optimizer``, Python >= 3.12) runs in its own
virtual environment, which this script creates when it is missing (from a pyenv
Python 3.12, ``~/.pyenv/versions/3.12.*``). Both sides solve the peer's lv_97bus
network with its default costs and limits; the peer with its projected-gradient
("gp") algorithm, its defaults (alpha 0.5, tol 1e-3, CLARABEL) and
``loading_meas_side="to"`` (with its default "from" its result overloads the
transformer by 1.5 %); ours with :class:`feedbackopt.ProjectedGradient`, alpha 0.5,
sensitivities from the power-flow Jacobian at every step.

Timing: per iteration, the peer's step (its cvxpy QP) plus its power flow, measured
by wrapping its two methods with timers; ours, the whole closed loop divided by the
number of steps. BLAS runs single-threaded on both sides (``OPENBLAS_NUM_THREADS=1``
and friends, set before numpy is imported), since multi-threaded BLAS only slows
these small problems down.

Usage::

    python benchmarks/bench_grid_peer.py [--repeats 3] [--peer-venv /tmp/peer-venv] [--json FILE]

With --mv (default: 1-MV-rural--0-sw and 1-MV-rural--2-sw), the same on SimBench MV nets
exported with :func:`feedbackopt.grid.to_peer_json`; when the peer fails on one, its row
says so with its last error line.

This is a benchmark, not a test: it needs the network (pip) the first time.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import glob  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import feedbackopt as fo  # noqa: E402
from _results import write_results  # noqa: E402
from feedbackopt import grid  # noqa: E402

NETWORK = grid.DATA_DIR / "lv_97bus.json"

#: run inside the peer's virtual environment; prints one JSON line
PEER_RUNNER = r'''
import contextlib, io, json, sys, time
import numpy as np
from power_grid_model import ComponentType
from grid_feedback_optimizer.models.loader import load_network
from grid_feedback_optimizer.engine import solve as solve_mod
from grid_feedback_optimizer.engine.grad_proj_optimizer import GradientProjectionOptimizer
from grid_feedback_optimizer.engine.powerflow import PowerFlowSolver

path, side = sys.argv[1], sys.argv[2]
timers = {"step": [], "power_flow": []}

def timed(cls, name, key):
    inner = getattr(cls, name)
    def wrapper(self, *a, **k):
        t = time.perf_counter()
        try:
            return inner(self, *a, **k)
        finally:
            timers[key].append(time.perf_counter() - t)
    setattr(cls, name, wrapper)

timed(GradientProjectionOptimizer, "solve_problem", "step")
timed(PowerFlowSolver, "run", "power_flow")
net = load_network(path)
out = io.StringIO()
t0 = time.perf_counter()
with contextlib.redirect_stdout(out):
    res = solve_mod.solve(net, algorithm="gp", loading_meas_side=side, record_iterates=False)
total = time.perf_counter() - t0
g = np.asarray(res.final_gen_update)
cost = float(sum(x.c1_p * p + x.c2_p * (p - x.p_norm) ** 2 + x.c1_q * q
                 + x.c2_q * (q - x.q_norm) ** 2 for x, (p, q) in zip(net.renew_gens, g)))
fo_ = res.final_output
v = np.asarray(fo_[ComponentType.node]["u_pu"])
vmax = np.array([b.u_pu_max for b in net.buses]); vmin = np.array([b.u_pu_min for b in net.buses])
line = np.asarray(fo_[ComponentType.line]["loading"])
trafo = (np.asarray(fo_[ComponentType.transformer]["loading"])
         if ComponentType.transformer in fo_ else np.zeros(1))
steps = np.array(timers["step"]); flows = np.array(timers["power_flow"])
n = len(steps)
print(json.dumps({
    "iterations": n, "total_s": total,
    "ms_per_iteration": 1e3 * float(steps.sum() + flows[-n:].sum()) / n,
    "ms_step": 1e3 * float(steps.mean()), "ms_power_flow": 1e3 * float(flows.mean()),
    "cost": cost, "voltage_violation": float(max(0.0, (v - vmax).max(), (vmin - v).max())),
    "line_violation": float(max(0.0, (line - 1).max())),
    "trafo_violation": float(max(0.0, (trafo - 1).max())),
    "v_max": float(v.max()), "max_trafo_loading": float(trafo.max()),
    "reported": "converged" if "Converged" in out.getvalue() else "not converged",
    "infeasible_steps": out.getvalue().count("infeasible"),
}))
'''


def ensure_peer_venv(venv: Path) -> Path:
    """The peer's interpreter; create the venv and install the peer when missing."""
    python = venv / "bin" / "python"
    if python.exists():
        check = subprocess.run([str(python), "-c", "import grid_feedback_optimizer"],
                               capture_output=True)
        if check.returncode == 0:
            return python
    candidates = sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.12.*/bin/python")))
    if not candidates:
        sys.exit("no Python 3.12 under ~/.pyenv/versions: grid-feedback-optimizer needs >= 3.12")
    print(f"creating {venv} with {candidates[-1]} and installing grid-feedback-optimizer ...",
          file=sys.stderr)
    subprocess.run([candidates[-1], "-m", "venv", str(venv)], check=True)
    subprocess.run([str(python), "-m", "pip", "install", "-q", "grid-feedback-optimizer"],
                   check=True)
    return python


def run_peer(python: Path, side: str, network: Path = NETWORK, *,
             timeout: float | None = None) -> dict:
    """The peer's GP on ``network``; when it fails, ``reported`` says so and ``error`` why."""
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as fh:
        fh.write(PEER_RUNNER)
        runner = fh.name
    try:
        proc = subprocess.run([str(python), runner, str(network), side], capture_output=True,
                              text=True, env=dict(os.environ, MPLBACKEND="Agg"),
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"reported": "did not finish", "error": f"still running after {timeout:g} s"}
    finally:
        os.unlink(runner)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        return {"reported": "failed", "error": lines[-1] if lines else f"exit {proc.returncode}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_ours(*, update: str | int = "every-step", algorithm: str = "projected-gradient",
             facets: int = 32, network: Path = NETWORK, factorized: bool | str = "auto") -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        net = grid.load_network(network)
    plant = grid.GridPlant(net)
    problem = grid.grid_problem(plant, facets=facets)
    sens = grid.PowerFlowSensitivity(plant, update, factorized=factorized)
    if algorithm == "projected-gradient":
        ctrl: fo.Controller = fo.ProjectedGradient(problem, 0.5, sensitivity=sens)
    else:
        ctrl = fo.PrimalDual(problem, 0.5, dual_step_size=2000.0, sensitivity=sens)
    u0 = plant.initial_input()
    t0 = time.perf_counter()
    res = fo.simulate(plant, ctrl, u0, 1000, tol=1e-6)
    elapsed = time.perf_counter() - t0
    if res.status == "infeasible":
        return {"reported": res.status, "message": res.message}
    y = res.y_final
    v = y[plant.voltage_slice]
    return {
        "iterations": res.n_steps, "ms_per_iteration": 1e3 * elapsed / res.n_steps,
        "cost": float(res.cost[-1] * plant.unit_scale**2),
        "voltage_violation": float(max(0.0, (v - plant.v_max).max(), (plant.v_min - v).max())),
        "line_violation": float(max(0.0, (y[plant.line_slice] - 1).max())),
        "trafo_violation": float(max(0.0, (y[plant.transformer_slice] - 1).max())),
        "v_max": float(v.max()), "max_trafo_loading": float(y[plant.transformer_slice].max()),
        "reported": res.status,
    }


def mv_rows(python: Path, version: str, codes: list[str], repeats: int,
            timeout: float) -> dict[str, dict]:
    """Both sides on SimBench MV nets exported with :func:`feedbackopt.grid.to_peer_json`."""
    import simbench as sb

    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for code in codes:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                net = sb.get_simbench_net(code)
                # the peer's schema has no source impedance: both sides get its default
                path = grid.to_peer_json(net, Path(tmp) / f"{code}.json",
                                         source_impedance=False)
            size = grid.read_peer_json(path)
            label = f"{code} ({size.n_buses} buses, {size.n_generators} PV units)"
            peer, ours = [], []
            for _ in range(repeats):
                peer.append(run_peer(python, "to", path, timeout=timeout))
                ours.append(run_ours(network=path))
            rows[f"{label}: grid-feedback-optimizer {version} gp, loading side 'to'"] = \
                _best(peer)
            rows[f"{label}: feedbackopt ProjectedGradient, sensitivity every step"] = _best(ours)
    return rows


def _print_table(rows: dict[str, dict], ref_key: str) -> None:
    ref = rows[ref_key]
    print("| implementation | iterations | ms / iteration | speed-up vs peer | final cost (W^2) "
          "| cost vs peer | max voltage viol. (pu) | max loading viol. | status reported |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for name, r in rows.items():
        if "iterations" not in r:
            print(f"| {name} | - | - | - | - | - | - | - | {r['reported']}: "
                  f"{r.get('error', r.get('message', ''))[:200]} |")
            continue
        load_v = max(r["line_violation"], r["trafo_violation"])
        speed = (f"{ref['ms_per_iteration'] / r['ms_per_iteration']:.1f}x"
                 if "ms_per_iteration" in ref else "-")
        rel = (f"{100 * (r['cost'] / ref['cost'] - 1):+.3f} %"
               if ref.get("cost") else "-")
        print(f"| {name} | {r['iterations']} | {r['ms_per_iteration']:.2f} | {speed} | "
              f"{r['cost']:.6e} | {rel} | {r['voltage_violation']:.1e} | {load_v:.1e} | "
              f"{r['reported']} |")


def _table_rows(rows: dict[str, dict], ref_key: str) -> list[dict]:
    """The rows of :func:`_print_table` as dicts (for ``benchmarks/results``)."""
    ref = rows[ref_key]
    out = []
    for name, r in rows.items():
        if "iterations" not in r:
            out.append({"implementation": name, "status": r.get("reported"),
                        "message": str(r.get("error", r.get("message", "")))[:200]})
            continue
        out.append({
            "implementation": name, "iterations": r["iterations"],
            "ms_per_iteration": r.get("ms_per_iteration"),
            "speedup_vs_peer": (ref["ms_per_iteration"] / r["ms_per_iteration"]
                                if "ms_per_iteration" in ref and r.get("ms_per_iteration")
                                else None),
            "final_cost": r.get("cost"),
            "cost_vs_peer_percent": (100 * (r["cost"] / ref["cost"] - 1)
                                     if ref.get("cost") and r.get("cost") is not None else None),
            "max_voltage_violation": r.get("voltage_violation"),
            "max_loading_violation": max(r["line_violation"], r["trafo_violation"]),
            "status": r.get("reported")})
    return out


def _best(runs: list[dict]) -> dict:
    out = dict(runs[0])
    if all("ms_per_iteration" in r for r in runs):
        out["ms_per_iteration"] = float(np.median([r["ms_per_iteration"] for r in runs]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each side (median)")
    parser.add_argument("--peer-venv", type=Path, default=Path("/tmp/peer-venv"))
    parser.add_argument("--json", type=Path, default=None, help="write the numbers here")
    parser.add_argument("--mv", nargs="*", default=["1-MV-rural--0-sw", "1-MV-rural--2-sw"],
                        metavar="GRID_CODE",
                        help="SimBench nets to export and run on both sides (needs simbench; "
                             "none: skip)")
    parser.add_argument("--mv-repeats", type=int, default=1, help="runs of each side on MV")
    parser.add_argument("--peer-timeout", type=float, default=900.0,
                        help="seconds the peer may take on one MV net")
    args = parser.parse_args()
    python = ensure_peer_venv(args.peer_venv)
    version = subprocess.run([str(python), "-m", "pip", "show", "grid-feedback-optimizer"],
                             capture_output=True, text=True).stdout
    version = next((ln.split()[-1] for ln in version.splitlines() if ln.startswith("Version")),
                   "?")
    rows: dict[str, dict] = {}
    peer_to, peer_from, ours, every2, fixed, pd_, dense = [], [], [], [], [], [], []
    for _ in range(args.repeats):  # interleaved, so that machine load hits both sides alike
        peer_to.append(run_peer(python, "to"))
        ours.append(run_ours())
        dense.append(run_ours(factorized=False))
        every2.append(run_ours(update=2))
        fixed.append(run_ours(update="fixed"))
        pd_.append(run_ours(algorithm="primal-dual"))
    peer_from.append(run_peer(python, "from"))
    rows[f"grid-feedback-optimizer {version} gp, loading side 'to'"] = _best(peer_to)
    rows[f"grid-feedback-optimizer {version} gp, loading side 'from' (its default)"] = \
        _best(peer_from)
    rows["feedbackopt ProjectedGradient, sensitivity every step"] = _best(ours)
    rows["feedbackopt ProjectedGradient, sensitivity every step, dense dy/du "
         "(factorized=False)"] = _best(dense)
    rows["feedbackopt ProjectedGradient, sensitivity every 2 steps"] = _best(every2)
    rows["feedbackopt ProjectedGradient, sensitivity fixed at start (as the peer)"] = _best(fixed)
    rows["feedbackopt PrimalDual (gamma 2000), sensitivity every step"] = _best(pd_)
    print(f"lv_97bus (97 buses, 54 PV units), {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}, BLAS threads 1, median of {args.repeats}\n")
    _print_table(rows, f"grid-feedback-optimizer {version} gp, loading side 'to'")
    # an impossible problem: the source holds bus 0 at 1.0 pu, its limit says 0.99
    data = json.loads((grid.DATA_DIR / "simple_example.json").read_text())
    data["buses"][0]["u_pu_max"] = 0.99
    with tempfile.TemporaryDirectory() as tmp:
        bad = Path(tmp) / "impossible.json"
        bad.write_text(json.dumps(data))
        peer_bad = run_peer(python, "to", bad)
        ours_bad = run_ours(network=bad)
    print("\nsimple_example with bus 0 limited to 0.99 pu while its source holds 1.0 pu "
          "(the step QP is infeasible):\n")
    print("| implementation | status reported | message |")
    print("|---|---|---|")
    print(f"| grid-feedback-optimizer {version} gp | {peer_bad['reported']} after "
          f"{peer_bad['iterations']} iteration(s) | its QP solver said infeasible "
          f"{peer_bad['infeasible_steps']} time(s) (printed, not returned) |")
    print(f"| feedbackopt ProjectedGradient | {ours_bad['reported']} | "
          f"{ours_bad.get('message', '')[:160]}... |")
    rows["impossible: peer"] = peer_bad
    rows["impossible: feedbackopt"] = ours_bad
    if args.mv:
        mv = mv_rows(python, version, args.mv, args.mv_repeats, args.peer_timeout)
        print("\nSimBench MV nets, exported with feedbackopt.grid.to_peer_json (closed bus-bus "
              "switches fused, source impedance left at the peer's default); both sides read "
              f"the same file; median of {args.mv_repeats}:\n")
        for code in args.mv:
            part = {k: v for k, v in mv.items() if k.startswith(code + " ")}
            _print_table(part, next(k for k in part if "grid-feedback-optimizer" in k))
            print()
        rows.update(mv)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    peer_key = f"grid-feedback-optimizer {version} gp, loading side 'to'"
    lv = {k: v for k, v in rows.items() if not k.startswith(("impossible", *args.mv))}
    tables = {"lv_97bus": _table_rows(lv, peer_key),
              "impossible": [{"implementation": k.split(": ", 1)[1], "status": v.get("reported"),
                              "iterations": v.get("iterations"),
                              "message": str(v.get("message", ""))[:200]}
                             for k, v in rows.items() if k.startswith("impossible")]}
    for code in args.mv or []:
        part = {k: v for k, v in rows.items() if k.startswith(code + " ")}
        if part:
            tables[code] = _table_rows(part, next(k for k in part if "grid-feedback-optimizer" in k))
    ours_key = "feedbackopt ProjectedGradient, sensitivity every step"
    figures = {"peer_version": version}
    if "ms_per_iteration" in rows[peer_key] and "ms_per_iteration" in rows[ours_key]:
        figures.update(speedup_vs_peer=rows[peer_key]["ms_per_iteration"]
                       / rows[ours_key]["ms_per_iteration"],
                       ms_per_iteration=rows[ours_key]["ms_per_iteration"],
                       ms_per_iteration_peer=rows[peer_key]["ms_per_iteration"])
    write_results("bench_grid_peer", figures=figures, tables=tables,
                  command="python " + " ".join(["benchmarks/bench_grid_peer.py", *sys.argv[1:]]),
                  notes=f"lv_97bus with the peer's default costs and limits, BLAS threads 1, "
                        f"median of {args.repeats} interleaved runs per side; ms per iteration "
                        "is the whole run's time over its iterations")
    return 0


if __name__ == "__main__":
    sys.exit(main())
