"""docs/img/online_faults.png: an online run of the paper's example with injected field faults.

The runner, a SimulatedClock (a 60-period run takes well under a second) and a PlantIO around
the example's plant, wrapped in a device that misbehaves on a fixed schedule: late
measurements, missing entries (held, then skipped), a refused set-point, a broken reading,
a slow tick, and a sink whose capability is derated for a while (it clips the set-points). The
counts and the final cost against a fault-free run go to benchmarks/results/online_faults.json.

    python docs/online_figure.py
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

os.environ.setdefault("MPLBACKEND", "Agg")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import feedbackopt as fo  # noqa: E402
from feedbackopt import online  # noqa: E402
from feedbackopt.examples import haberle2021 as ex  # noqa: E402

U0 = [0.9, -0.9]
N_STEPS = 80
PERIOD = 1.0
SCHEDULE = {"late": (8, 9), "nan": (16, 17, 18, 19), "reject": (26,), "wild": (34,), "slow": (42,),
            "derated": tuple(range(48, 56))}
CAPABILITY = 0.5  # while derated, the sink applies at most |u_i| <= 0.5


class MisbehavingDevice:
    """The example's plant behind a device that fails on SCHEDULE (tick = read count)."""

    def __init__(self, plant: fo.Plant, clock: online.SimulatedClock) -> None:
        self.io, self.clock, self.reads = online.PlantIO(plant), clock, 0
        self.jacobian = plant.jacobian

    def read(self) -> np.ndarray:
        k = self.reads
        self.reads += 1
        y = self.io.read()
        if k in SCHEDULE["late"]:
            self.clock.advance(0.7)  # past read_timeout = 0.5 s
        if k in SCHEDULE["nan"]:
            y = np.full_like(y, np.nan)
        if k in SCHEDULE["wild"]:
            y = np.full_like(y, 1e3)  # a broken sensor, outside the physical bounds
        return y

    def write(self, u: np.ndarray) -> np.ndarray:
        k = self.reads - 1
        if k in SCHEDULE["reject"]:
            raise online.SetpointRejected("device busy")
        if k in SCHEDULE["slow"]:
            self.clock.advance(2.4 * PERIOD)  # a tick slower than the period
        if k in SCHEDULE["derated"]:
            u = np.clip(u, -CAPABILITY, CAPABILITY)
        return self.io.write(u)


def main() -> None:
    from _results import write_results

    example = ex.make()
    clock = online.SimulatedClock()
    device = MisbehavingDevice(example.plant, clock)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "log"
        res = online.Runner(fo.ProjectedGradient(example.problem, 0.1), device, device, period=PERIOD,
                            u0=U0, clock=clock, log=log, read_timeout=0.5, missing="hold",
                            hold_periods=2, output_bounds=(-10.0, 10.0)).run(N_STEPS)
        fig = online.plot_log(log, title="The paper's example online, with injected faults")
        fig.savefig(ROOT / "docs" / "img" / "online_faults.png", dpi=110)
    ref = fo.simulate(example.plant, fo.ProjectedGradient(example.problem, 0.1), U0, N_STEPS)
    figures = {f"faults_{k}": v for k, v in res.faults.items()}
    figures.update(ticks=res.n_ticks, steps=res.n_steps, final_cost=float(res.cost[-1]),
                   final_violation=float(res.violation[-1]),
                   final_residual=float(res.residual[-1]), fault_free_cost=float(ref.cost[-1]),
                   fault_free_steps=ref.n_steps,
                   final_input_gap=float(np.abs(res.u[-1] - ref.u[-1]).max()))
    path = write_results("online_faults", figures=figures, command="python docs/online_figure.py",
                  notes="SimulatedClock; the fault-free reference is simulate on the same problem; "
                        "final_input_gap is the largest entry of |u_final - u_final(fault-free)|")
    render_table(path)


def render_table(results: Path) -> None:
    """Write the counts of ``results`` into docs/online.md between its online_faults markers."""
    import json

    figures = json.loads(results.read_text(encoding="utf-8"))["figures"]
    rows = ["| fault | ticks |", "|---|---|"]
    rows += [f"| `{k.removeprefix('faults_')}` | {v} |" for k, v in figures.items()
             if k.startswith("faults_")]
    rows += ["", "| run | value |", "|---|---|",
             f"| ticks (periods) | {figures['ticks']} |",
             f"| controller steps | {figures['steps']} |",
             f"| final cost | {figures['final_cost']:.6g} |",
             f"| final cost of the fault-free run | {figures['fault_free_cost']:.6g} |",
             f"| largest gap to the fault-free run's final input | {figures['final_input_gap']:.3g} |",
             f"| final output violation | {figures['final_violation']:.3g} |"]
    page = ROOT / "docs" / "online.md"
    text = page.read_text(encoding="utf-8")
    begin, end = "<!-- BEGIN online_faults -->", "<!-- END online_faults -->"
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    page.write_text(head + begin + "\n" + "\n".join(rows) + "\n" + end + tail, encoding="utf-8")


if __name__ == "__main__":
    main()
